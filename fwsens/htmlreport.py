"""``fwsens.htmlreport`` is :mod:`fwsens.app.io.htmlreport` (the same module object, under the name users import)."""

import sys

from fwsens.app.io import htmlreport

sys.modules[__name__] = htmlreport
