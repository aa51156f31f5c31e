"""What a generated kernel depends on, as one sha256 (standard library only: cheap to import).

The hash covers the model file, the private ``_*.py`` helpers beside it, and the
generator itself (its modules and templates). Model files are named by file name
(``models/<file>``), generator files by their path inside ``codegen/``, so a model
hashes the same wherever its file lives. The generated package repeats this
computation to refuse a kernel whose sources changed (``codegen/templates/__init__.py.j2``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

CODEGEN = Path(__file__).resolve().parent
TEMPLATES = CODEGEN / "templates"


def model_sources(path: Path) -> list[Path]:
    """The model file and the shared private helpers beside it (``_*.py``) it may build on."""
    return [path] + sorted(p for p in path.parent.glob("_*.py") if p.name != "__init__.py")


def generator_sources() -> list[Path]:
    """The generator itself: its modules and templates (a change to any can change the generated code)."""
    return sorted(CODEGEN.glob("*.py")) + sorted(TEMPLATES.glob("*.j2"))


def _digest(named: list[tuple[str, Path]]) -> str:
    h = hashlib.sha256()
    for name, p in named:
        h.update(name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _generator_named() -> list[tuple[str, Path]]:
    return [(p.relative_to(CODEGEN).as_posix(), p) for p in generator_sources()]


def source_sha256(path: Path) -> str:
    """sha256 over the model's sources and the generator: any change to them makes the compiled kernel stale."""
    return _digest([("models/" + p.name, p) for p in model_sources(Path(path))] + _generator_named())


def generator_sha256() -> str:
    return _digest(_generator_named())
