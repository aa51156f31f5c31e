"""The reproduction of the study: its runs (:mod:`~fwsens.app.study.study`, public as :mod:`fwsens.study`),
its findings as computed predicates (:mod:`~fwsens.app.study.claims`) and its report
(:mod:`~fwsens.app.study.report`)."""
