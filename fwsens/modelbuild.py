"""``fwsens.modelbuild`` is :mod:`fwsens.model.build` (the same module object, under the name users import)."""

import sys

from fwsens.model import build

sys.modules[__name__] = build
