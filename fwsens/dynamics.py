"""``fwsens.dynamics`` is :mod:`fwsens.analysis.dynamics` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import dynamics

sys.modules[__name__] = dynamics
