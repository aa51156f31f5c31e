"""``fwsens.claims`` is :mod:`fwsens.app.study.claims` (the same module object, under the name users import)."""

import sys

from fwsens.app.study import claims

sys.modules[__name__] = claims
