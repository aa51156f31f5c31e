"""The application on top of the library: configuration files, output directories, tables, figures,
reports, the study and the command line. Nothing below :mod:`fwsens.app` imports it.

Its layers, lowest first: :mod:`~fwsens.app.io` (reading and writing), :mod:`~fwsens.app.products`
(the tables and figures of a run), :mod:`~fwsens.app.study` (the study, its claims and its report) and
:mod:`~fwsens.app.cli` (one module per command).
"""
