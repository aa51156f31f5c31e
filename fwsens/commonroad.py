"""``fwsens.commonroad`` is :mod:`fwsens.app.io.commonroad` (the same module object, under the name users import)."""

import sys

from fwsens.app.io import commonroad

sys.modules[__name__] = commonroad
