"""Reading and writing: configuration files (:mod:`~fwsens.app.io.config`), atomic output directories and
tables (:mod:`~fwsens.app.io.outputs`), HTML reports (:mod:`~fwsens.app.io.htmlreport`) and CommonRoad's
parameter sets (:mod:`~fwsens.app.io.commonroad`, public as :mod:`fwsens.commonroad`).
"""
