"""``fwsens.metrics`` is :mod:`fwsens.analysis.metrics` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import metrics

sys.modules[__name__] = metrics
