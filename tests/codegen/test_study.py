"""The errata check finds exactly the study's misprints, with the right symbolic differences."""

import json
import subprocess
import sys

import pytest
import sympy as sp

from codegen import study
from tests.support import ROOT


def test_every_printed_entry_is_compared(derivation):
    entries = study.compare(derivation)
    # Eq. 3: 2 rows, Eq. 8: 2x2, A.1-A.6: 2 rows each
    assert len(entries) == 2 + 4 + 12
    assert {e.equation for e in entries} == {"3", "8", "A.1", "A.2", "A.3", "A.4", "A.5", "A.6"}


def test_errata_are_the_two_misprints(derivation):
    spec = derivation.spec
    bad = {(e.equation, e.row, e.col): e for e in study.errata(derivation)}
    assert set(bad) == {("8", 2, 2), ("A.5", 2, None)}
    s = {str(q.symbol): q.symbol for q in spec.all_quantities()}
    # A22 printed with the wrong sign: printed - derived = 4 (lf^2 Kf + lr^2 Kr) / (I V)
    expected_8 = 4 * (s["l_f"] ** 2 * s["K_f"] + s["l_r"] ** 2 * s["K_r"]) / (s["I"] * s["V"])
    assert sp.simplify(bad[("8", 2, 2)].difference - expected_8) == 0
    # A.5 row 2: the r coefficient printed -2 lf Kf/(I V), derived -4 lf Kf/(I V)
    expected_a5 = 2 * s["l_f"] * s["K_f"] * s["r"] / (s["I"] * s["V"])
    assert sp.simplify(bad[("A.5", 2, None)].difference - expected_a5) == 0


def test_a_misprint_in_the_transcription_would_be_caught(derivation, monkeypatch):
    """The comparison is not vacuous: corrupt a correct entry and it is reported."""
    corrupted = dict(study.APPENDIX)
    corrupted["A.3"] = ("-2/(m*V)*beta - 2*l_f/(m*V**2)*r + 3/(m*V)*delta_f", study.APPENDIX["A.3"][1])
    monkeypatch.setattr(study, "APPENDIX", corrupted)
    eqs = {(e.equation, e.row) for e in study.errata(derivation)}
    assert ("A.3", 1) in eqs


@pytest.mark.parametrize("flag", ["--json"])
def test_verify_cli_json(flag):
    out = subprocess.run([sys.executable, "-m", "codegen", "verify", flag], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    rows = json.loads(out)
    assert [(r["equation"], r["row"], r["col"]) for r in rows] == [("8", 2, 2), ("A.5", 2, None)]
    for r in rows:
        assert set(r) >= {"equation", "row", "col", "printed", "derived", "difference"}


def test_verify_cli_table():
    out = subprocess.run([sys.executable, "-m", "codegen", "verify"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    assert "2 misprint(s)" in out and "A.5" in out


def test_study_json_matches_fresh_verification(derivation):
    data = json.loads((ROOT / "generated" / "bicycle_fws" / "study.json").read_text())
    assert data["errata"] == [e.as_dict() for e in study.errata(derivation)]
    assert data["replay_variants"] == {"8": "printed_8", "A.1": "", "A.2": "", "A.3": "", "A.4": "",
                                       "A.5": "printed_A5", "A.6": ""}
