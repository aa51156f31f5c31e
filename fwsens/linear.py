"""``fwsens.linear`` is :mod:`fwsens.analysis.linear` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import linear

sys.modules[__name__] = linear
