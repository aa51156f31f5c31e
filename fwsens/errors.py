"""Exceptions of fwsens. Bad input is always a plain ValueError naming the field."""

from __future__ import annotations

from typing import Any


class ModelBuildError(RuntimeError):
    """A generated model cannot be used as compiled (stale or missing build)."""


class MissingDependencyError(ModelBuildError, ImportError):
    """What the task needs is not installed; the message names the command that installs it (the CLI: exit 2).
    An ImportError too, as the failed import it stands for."""


class FwsensWarning(UserWarning):
    """A result computed as asked that may not be what was meant; the message says why and what to do."""


class UnstableRunWarning(FwsensWarning):
    """The vehicle is unstable at the run's speed (beyond its critical speed): its states and sensitivities grow
    without bound, and the numbers describe no car that drives (the CLI flags the same runs)."""


class TimeSpanWarning(FwsensWarning):
    """``t=(t0, t1)`` asks for outputs at those two times only, not for a span as scipy's ``t_span`` means."""


class ImplausibleValueWarning(FwsensWarning):
    """A design variable in the model's range that no road vehicle has (a wheelbase of 100 m, a mass of 10 g):
    most often a unit slip (:meth:`fwsens.Model.implausible`)."""


class CacheRepairWarning(FwsensWarning):
    """A cached build of a user's model file was broken (a truncated or foreign kernel) and was built again."""


class SolverError(RuntimeError):
    """An integrator failed; the message says what the integrator reported."""


class BatchSolverError(SolverError):
    """Some vehicles of a batch failed, the others were solved.

    The message names the first failed row, how many failed and what the integrator reported for
    that row. ``rows`` holds every failed row (ascending, as rows of the caller's ``params``); the
    output array the batch wrote into holds every other row's solution (a failed row is NaN).

    Examples
    --------
    >>> from fwsens.errors import BatchSolverError, SolverError
    >>> err = BatchSolverError("cvodes: row 3 of params failed", rows=[3, 7])
    >>> isinstance(err, SolverError), list(err.rows)
    (True, [3, 7])
    """

    def __init__(self, message: str, rows: Any = (), detail: str = "") -> None:
        super().__init__(message)
        self.rows = rows
        #: what the integrator reported for the first failed row
        self.detail = detail

    #: How many failed rows the message lists.
    LISTED = 10

    @classmethod
    def of(cls, name: str, rows: Any, n: int, detail: str) -> BatchSolverError:
        """The error of ``rows`` (ascending) failed of a batch of ``n``, ``detail`` the first one's failure."""
        rows = list(map(int, rows))
        listed = ", ".join(map(str, rows[: cls.LISTED])) + (", ..." if len(rows) > cls.LISTED else "")
        others = "none solved" if len(rows) == n else "the others are solved"
        return cls(f"{name}: row {rows[0]} of params failed ({len(rows)} of {n} rows of this batch failed: {listed}; "
                   f"{others}): {detail}", rows=rows, detail=detail)

    def __reduce__(self) -> tuple[Any, ...]:
        # (a Dask worker sends it to the client pickled; the default would drop rows)
        return (type(self), (str(self), self.rows, self.detail))
