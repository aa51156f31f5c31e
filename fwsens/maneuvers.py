"""``fwsens.maneuvers`` is :mod:`fwsens.model.inputs` (the same module object, under the name users import)."""

import sys

from fwsens.model import inputs

sys.modules[__name__] = inputs
