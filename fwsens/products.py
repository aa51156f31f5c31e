"""``fwsens.products`` is :mod:`fwsens.app.products.tables` (the same module object, under the name users import)."""

import sys

from fwsens.app.products import tables

sys.modules[__name__] = tables
