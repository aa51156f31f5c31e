"""Exceptions of fwsens. Bad input is always a plain ValueError naming the field."""


class ModelBuildError(RuntimeError):
    """A generated model cannot be used as compiled (stale or missing build)."""


class SolverError(RuntimeError):
    """An integrator failed; the message says what the integrator reported."""
