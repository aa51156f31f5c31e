"""``fwsens.equilibrium`` is :mod:`fwsens.analysis.equilibrium` (the same module object,
under the name users import)."""

import sys

from fwsens.analysis import equilibrium

sys.modules[__name__] = equilibrium
