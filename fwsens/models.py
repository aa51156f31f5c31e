"""``fwsens.models`` is :mod:`fwsens.model.core` (the same module object, under the name users import)."""

import sys

from fwsens.model import core

sys.modules[__name__] = core
