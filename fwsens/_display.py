"""Compact text and HTML summaries of results for notebooks (``__repr__`` / ``_repr_html_``).

No fwsens imports here: models, simulation and the analysis modules all use it.
"""

from __future__ import annotations

import html
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np


def names(items: Iterable[Any], limit: int = 8) -> str:
    """``a, b, c`` (at most ``limit`` names, then ``... (n)``)."""
    items = [str(i) for i in items]
    if len(items) > limit:
        return ", ".join(items[:limit]) + f", ... ({len(items)})"
    return ", ".join(items)


def num(x: Any) -> str:
    """A number in 4 significant digits (``nan`` as is)."""
    try:
        return f"{float(x):.4g}"
    except (TypeError, ValueError):
        return str(x)


def span(t: np.ndarray, unit: str = "s") -> str:
    """``[t0, t1] s`` of a time grid (``[]`` if empty)."""
    t = np.asarray(t)
    if t.size == 0:
        return "[]"
    return f"[{num(t.min())}, {num(t.max())}] {unit}".rstrip()


def table(title: str, rows: Sequence[tuple[str, Any]], header: Sequence[str] | None = None,
          body: Sequence[Sequence[Any]] = ()) -> str:
    """A small HTML block: a bold title, a key/value table and an optional second table (escaped)."""
    e = html.escape
    out = [f"<div><strong>{e(title)}</strong>", '<table class="fwsens-summary">']
    out += [f"<tr><th style=\"text-align:left\">{e(str(k))}</th><td style=\"text-align:left\">{e(str(v))}</td></tr>"
            for k, v in rows]
    out.append("</table>")
    if header:
        out.append('<table class="fwsens-detail"><tr>' + "".join(f"<th>{e(str(h))}</th>" for h in header) + "</tr>")
        out += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in body]
        out.append("</table>")
    out.append("</div>")
    return "\n".join(out)
