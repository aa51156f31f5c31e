"""``fwsens.standards`` is :mod:`fwsens.analysis.standards` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import standards

sys.modules[__name__] = standards
