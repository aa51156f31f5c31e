"""The products of a set of runs: tidy tables (:mod:`~fwsens.app.products.tables`) and the figures drawn
from them (:mod:`~fwsens.app.products.figures`)."""
