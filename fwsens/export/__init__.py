"""Exports of a model to other tools: :func:`fmu` writes a Functional Mock-up Unit (FMI 2.0 / 3.0, Model Exchange
or Co-Simulation) whose outputs are the states, their trajectory sensitivities and the model's outputs."""

from fwsens.export.fmu import FMI_VERSIONS, KINDS, availability, fmu

__all__ = ["FMI_VERSIONS", "KINDS", "availability", "fmu"]
