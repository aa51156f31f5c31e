"""``fwsens.identify`` is :mod:`fwsens.inference.identify` (the same module object, under the name users import)."""

import sys

from fwsens.inference import identify

sys.modules[__name__] = identify
