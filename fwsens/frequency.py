"""``fwsens.frequency`` is :mod:`fwsens.analysis.frequency` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import frequency

sys.modules[__name__] = frequency
