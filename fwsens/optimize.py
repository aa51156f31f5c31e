"""``fwsens.optimize`` is :mod:`fwsens.inference.optimize` (the same module object, under the name users import)."""

import sys

from fwsens.inference import optimize

sys.modules[__name__] = optimize
