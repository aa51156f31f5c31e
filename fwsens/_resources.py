"""What this machine gives a computation: the CPUs this process may use and the memory a new allocation can
take (cgroup limits included); the checks that refuse a request larger than the memory."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import re
import sys

from fwsens._validation import format_bytes
from fwsens.errors import MissingDependencyError


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, else the machine's count), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


#: Allocations below this many bytes are not checked against the available memory (reading it costs time).
MEMORY_CHECK_FROM = 64 * 2 ** 20


def _cgroup_headroom() -> int | None:
    """Bytes the cgroup (v2) of this process may still allocate, None without a limit."""
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        if limit == "max":
            return None
        with open("/sys/fs/cgroup/memory.current") as f:
            return max(0, int(limit) - int(f.read().strip()))
    except (OSError, ValueError):
        return None


def available_memory() -> int | None:
    """Bytes of memory a new allocation can use without swapping, None where unknown: psutil's ``available``
    (on Linux the kernel's ``MemAvailable``), and at most the headroom of the process's cgroup."""
    import psutil  # deferred: ~75 ms to import, and only allocations above MEMORY_CHECK_FROM ask

    try:
        avail: int | None = int(psutil.virtual_memory().available)
    except (OSError, RuntimeError, AttributeError):  # a platform psutil cannot read
        avail = None
    headroom = _cgroup_headroom()
    if headroom is not None:
        avail = headroom if avail is None else min(avail, headroom)
    return avail


def check_memory(nbytes: int, what: str, hint: str) -> None:
    """ValueError if ``nbytes`` exceed the available memory: ``"{what} needs X, more than the Y of memory
    available; {hint}"``. Small sizes (below MEMORY_CHECK_FROM) and an unknown availability pass."""
    if nbytes < MEMORY_CHECK_FROM:
        return
    avail = available_memory()
    if avail is not None and nbytes > avail:
        raise ValueError(f"{what} needs {format_bytes(nbytes)}, more than the {format_bytes(avail)} of memory "
                         f"available; {hint}")


def extra_requirements(extra: str, fallback: list[str]) -> list[str]:
    """The requirements of fwsens's extra ``extra`` as installed (e.g. ``sympy>=1.12``): a command built from them
    works for a wheel, an sdist or a checkout alike, with no package index that knows fwsens (``fallback``: a
    checkout on sys.path that is not installed)."""
    try:
        reqs = importlib.metadata.requires("fwsens") or []
    except importlib.metadata.PackageNotFoundError:
        reqs = []
    found = [r.split(";")[0].strip() for r in reqs if re.search(rf"""extra\s*==\s*["']{re.escape(extra)}["']""", r)]
    return found or fallback


def install_command(requirements: list[str]) -> str:
    """``<this Python> -m pip install "req" ...``: the pip of the environment fwsens runs in (a bare ``pip`` may be
    another environment's when a venv is not activated)."""
    python = sys.executable or "python3"
    shown = python if " " not in python else f'"{python}"'
    return f"{shown} -m pip install " + " ".join(f'"{r}"' for r in requirements)


def require_extra(extra: str, modules: tuple[str, ...], task: str, fallback: list[str]) -> None:
    """A :class:`~fwsens.errors.MissingDependencyError` (one line, the CLI's exit 2) naming the ``pip install``
    command of the extra's requirements if one of ``modules`` is not installed."""
    missing = [name for name in modules if importlib.util.find_spec(name) is None]
    if missing:
        command = install_command(extra_requirements(extra, fallback))
        raise MissingDependencyError(f"{task} needs {' and '.join(missing)} (not installed); install "
                                     f"{'them' if len(missing) > 1 else 'it'} with `{command}`")
