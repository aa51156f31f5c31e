"""``fwsens.optimize_cli`` is :mod:`fwsens.app.cli.optimize` (the same module object, under the name users import)."""

import sys

from fwsens.app.cli import optimize

sys.modules[__name__] = optimize
