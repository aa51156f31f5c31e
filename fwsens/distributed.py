"""``fwsens.distributed`` is :mod:`fwsens.analysis.distributed` (the same module object,
under the name users import)."""

import sys

from fwsens.analysis import distributed

sys.modules[__name__] = distributed
