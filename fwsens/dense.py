"""``fwsens.dense`` is :mod:`fwsens.analysis.dense` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import dense

sys.modules[__name__] = dense
