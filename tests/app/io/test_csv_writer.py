"""The CSV fast path of :func:`fwsens.app.io.outputs.write_table` writes what pandas writes, byte for byte."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fwsens.app.io import outputs


def _frame(n: int, seed: int = 3) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    values = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n)
    values[:6] = [np.nan, np.inf, -np.inf, -0.0, 5e-324, 1.7976931348623157e308]
    text = np.array(["plain", "with, comma", 'with "quote"', "two\nlines", "", "é"], dtype=object)
    return pd.DataFrame({
        "speed_kmh": np.repeat([20.0, 40.0, 60.0, 80.0], -(-n // 4))[:n],  # few distinct values: formatted once
        "value": values,
        "single": np.float32(rng.normal(size=n)),
        "count": rng.integers(-10**12, 10**12, size=n),
        "flag": rng.integers(0, 2, size=n).astype(bool),
        "name": text[rng.integers(0, len(text), size=n)],
        "kind": pd.array(text[rng.integers(0, len(text), size=n)], dtype="string"),
    })


@pytest.mark.parametrize("n", [6, 7, 1000])
def test_write_table_is_dataframe_to_csv(tmp_path, n):
    frame = _frame(n)
    path = tmp_path / "t.csv"
    outputs.write_table(path, frame, ["a comment"])
    head, body = path.read_bytes().split(b"\n", 1)
    assert head == b"# a comment"
    # float32 is written as the float64 it widens to (read back bit for bit as float64); the rest as pandas does
    expected = frame.astype({"single": np.float64}).to_csv(index=False, lineterminator="\r\n", na_rep="nan")
    assert body == expected.encode()


def test_write_table_chunks_give_the_same_bytes(tmp_path, monkeypatch):
    frame = _frame(1000)
    whole, chunked = tmp_path / "a.csv", tmp_path / "b.csv"
    outputs.write_table(whole, frame)
    monkeypatch.setattr(outputs, "CSV_CHUNK_ROWS", 7)
    outputs.write_table(chunked, frame)
    assert whole.read_bytes() == chunked.read_bytes()


def test_write_table_of_frames_is_their_concatenation(tmp_path):
    frame = _frame(1000)
    parts = [frame.iloc[a:b] for a, b in ((0, 1), (1, 300), (300, 301), (301, 1000))]
    whole, streamed = tmp_path / "a.csv", tmp_path / "b.csv"
    outputs.write_table(whole, frame, ["c"])
    outputs.write_table(streamed, iter(parts), ["c"])
    assert whole.read_bytes() == streamed.read_bytes()
    # a frame of other columns, or none at all, is refused
    with pytest.raises(ValueError, match="columns"):
        outputs.write_table(tmp_path / "c.csv", [frame, frame[["value"]]])
    with pytest.raises(ValueError, match="no frame"):
        outputs.write_table(tmp_path / "d.csv", [])
