"""Collection rules for the whole checkout (the fixtures live in tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

_SHIM = "sys.modules[__name__] = "


def pytest_ignore_collect(collection_path: Path, config) -> bool | None:  # noqa: ANN001
    """Skip the re-export modules of fwsens (``fwsens/metrics.py`` is ``fwsens.analysis.metrics``): their
    doctests are the moved module's, collected once where it lives."""
    if collection_path.suffix == ".py" and collection_path.parent.name == "fwsens" and \
            _SHIM in collection_path.read_text(encoding="utf-8"):
        return True
    return None
