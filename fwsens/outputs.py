"""``fwsens.outputs`` is :mod:`fwsens.app.io.outputs` (the same module object, under the name users import)."""

import sys

from fwsens.app.io import outputs

sys.modules[__name__] = outputs
