"""``fwsens.fitting`` is :mod:`fwsens.app.cli.fit` (the same module object, under the name users import)."""

import sys

from fwsens.app.cli import fit

sys.modules[__name__] = fit
