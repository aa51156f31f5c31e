"""``fwsens.validity`` is :mod:`fwsens.analysis.validity` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import validity

sys.modules[__name__] = validity
