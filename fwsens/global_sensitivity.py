"""``fwsens.global_sensitivity`` is :mod:`fwsens.analysis.global_sensitivity` (the same module object,
under the name users import)."""

import sys

from fwsens.analysis import global_sensitivity

sys.modules[__name__] = global_sensitivity
