"""``fwsens.config`` is :mod:`fwsens.app.io.config` (the same module object, under the name users import)."""

import sys

from fwsens.app.io import config

sys.modules[__name__] = config
