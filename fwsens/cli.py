"""``fwsens.cli`` is :mod:`fwsens.app.cli.main` (the same module object, under the name users import)."""

import sys

from fwsens.app.cli import main

sys.modules[__name__] = main
