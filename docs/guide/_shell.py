"""Run a command line as a reader would type it (used by hidden cells of the executed guide pages).

``shell("fwsens study --out study-out")`` prints ``$ fwsens study --out study-out``
and the command's output, and raises if it fails, so a broken command fails the
documentation build. ``fwsens`` runs as ``python -m fwsens`` and ``python`` as the
Python that builds the docs, so the page shows what the installed package does.
"""

from __future__ import annotations

import shlex
import subprocess
import sys


def shell(command: str, cwd: str | None = None) -> None:
    args = shlex.split(command, comments=True)
    if args[0] == "fwsens":
        args = [sys.executable, "-m", "fwsens", *args[1:]]
    elif args[0] == "python":
        args = [sys.executable, *args[1:]]
    proc = subprocess.run(args, cwd=cwd, capture_output=True, text=True)
    print(f"$ {command}")
    print(proc.stdout + proc.stderr, end="")
    if proc.returncode != 0:
        raise RuntimeError(f"`{command}` exited with code {proc.returncode}")
