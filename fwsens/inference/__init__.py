"""Layer 5, inference from data and toward a design: measured runs (:mod:`~fwsens.inference.measurements`,
public as :mod:`fwsens.measurements`), identification (:mod:`fwsens.identify`) and design optimisation
(:mod:`fwsens.optimize`).
"""
