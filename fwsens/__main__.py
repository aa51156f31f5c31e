"""``python -m fwsens ...`` is the ``fwsens`` command."""

from fwsens.app.cli.main import main

raise SystemExit(main())
