"""``fwsens.adjoint`` is :mod:`fwsens.analysis.adjoint` (the same module object, under the name users import)."""

import sys

from fwsens.analysis import adjoint

sys.modules[__name__] = adjoint
