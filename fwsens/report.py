"""``fwsens.report`` is :mod:`fwsens.app.study.report` (the same module object, under the name users import)."""

import sys

from fwsens.app.study import report

sys.modules[__name__] = report
