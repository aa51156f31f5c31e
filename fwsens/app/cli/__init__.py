"""The ``fwsens`` command line: the parser and the shared runner in :mod:`~fwsens.app.cli.main`, one module
per command beside it."""
