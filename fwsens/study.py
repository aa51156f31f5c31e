"""``fwsens.study`` is :mod:`fwsens.app.study.study` (the same module object, under the name users import)."""

import sys

from fwsens.app.study import study

sys.modules[__name__] = study
