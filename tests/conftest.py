"""Shared fixtures: the compiled model and its sympy derivation (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens


@pytest.fixture(scope="session")
def model() -> fwsens.Model:
    return fwsens.load_model("bicycle_fws")


@pytest.fixture(scope="session")
def derivation():
    from codegen.derive import derive
    from codegen.models import bicycle_fws

    return derive(bicycle_fws.build())


@pytest.fixture(scope="session")
def nominal(model) -> np.ndarray:
    return np.array([model.nominal[n] for n in model.parameter_names])


def pytest_terminal_summary(terminalreporter) -> None:  # noqa: ANN001
    """The fuzz tests' outcome counts (cases tried, outcomes by kind), for the record."""
    import sys

    fuzz = sys.modules.get("tests.test_fuzz")
    if fuzz is None:
        return
    for target, counts in fuzz.OUTCOMES.items():
        if counts:
            parts = ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))
            terminalreporter.write_line(f"fuzz {target}: {sum(counts.values())} cases ({parts})")


@pytest.fixture(scope="session")
def full_study(tmp_path_factory):
    """The full study as ``fwsens study`` runs it (the derived run and every replay, the default sweep), once per
    session: ``(out, result)``, the command's output directory and the :class:`fwsens.app.study.study.Study` it
    computed and wrote (taken from its call of ``study.run``)."""
    # deferred: the study's modules import pandas, scipy and matplotlib; only a session that uses the study needs them
    from fwsens.app.cli import main as cli
    from fwsens.app.study import study

    computed = []
    run = study.run

    def recorded(**kwargs):
        computed.append(run(**kwargs))
        return computed[-1]

    out = tmp_path_factory.mktemp("study") / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(study, "run", recorded)
        assert cli.main(["study", "--out", str(out), "--quiet"]) == 0  # the default: every misprint replayed
    (result,) = computed
    return out, result
