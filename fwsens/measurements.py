"""``fwsens.measurements`` is :mod:`fwsens.inference.measurements` (the same module object,
under the name users import)."""

import sys

from fwsens.inference import measurements

sys.modules[__name__] = measurements
