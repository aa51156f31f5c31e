"""``python -m fwsens ...`` is the ``fwsens`` command."""

from fwsens.cli import main

raise SystemExit(main())
