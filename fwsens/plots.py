"""``fwsens.plots`` is :mod:`fwsens.app.products.figures` (the same module object, under the name users import)."""

import sys

from fwsens.app.products import figures

sys.modules[__name__] = figures
