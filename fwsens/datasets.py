"""``fwsens.datasets`` is :mod:`fwsens.simulation.results` (the same module object, under the name users import)."""

import sys

from fwsens.simulation import results

sys.modules[__name__] = results
