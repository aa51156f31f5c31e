"""Local Sphinx extension: tables built from fwsens's own records, so they cannot drift.

``.. fwsens-backends::`` renders :data:`fwsens.solvers.METHODS`: one table of the
backends (name, integrates, batch path, options type, first docstring line of the
solver), then one table per options type with every option's default, accepted
values (the option's validator) and its doc line, all read from the
:func:`fwsens.solvers.base.option` metadata of the dataclass fields.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective

from fwsens.app.io.htmlreport import math_html


def _cell(text: str) -> str:
    # one line of a list-table cell; a backslash or a pipe would be read as markup
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def _list_table(title: str, header: list[str], rows: list[list[str]], widths: str) -> list[str]:
    lines = [f".. list-table:: {title}", "   :header-rows: 1", f"   :widths: {widths}", ""]
    for row in [header, *rows]:
        lines.append(f"   * - {row[0]}")
        lines.extend(f"     - {cell}" for cell in row[1:])
    return lines + [""]


def _first_line(obj: Any) -> str:
    doc = (getattr(obj, "__doc__", None) or "").strip()
    return doc.splitlines()[0] if doc else ""


def backend_rst() -> list[str]:
    from fwsens.solvers import METHODS

    rows = []
    for name, b in METHODS.items():
        opts = b.options
        rows.append([f"``{name}``", "yes" if b.integrates else "no", "yes" if b.batch is not None else "no",
                     f":class:`~{opts.__module__}.{opts.__qualname__}`", _cell(_first_line(b.solve))])
    lines = _list_table("Backends (``fwsens.solvers.METHODS``)",
                        ["method", "integrates (rtol/atol)", "batch path", "options", "what"], rows, "12 10 8 20 50")
    seen: list[type] = []
    for b in METHODS.values():
        if b.options in seen:
            continue
        seen.append(b.options)
        users = ", ".join(f"``{n}``" for n, other in METHODS.items() if other.options is b.options)
        fields = [f for f in dataclasses.fields(b.options) if "validator" in f.metadata]
        if not fields:
            lines += [f"{users}: no options.", ""]
            continue
        rows = [[f"``{f.name}``", f"``{f.default!r}``", _cell(str(f.metadata["validator"])),
                 _cell(f.metadata.get("doc", ""))] for f in fields]
        opts = b.options
        lines += _list_table(f"Options of {users} (:class:`~{opts.__module__}.{opts.__qualname__}`)",
                             ["option", "default", "accepted", "meaning"], rows, "15 12 28 45")
        note = _first_line(opts)
        if note and not note.startswith("Options of"):  # that one only repeats the table's title
            lines += [_cell(note), ""]
    return lines


class BackendsDirective(SphinxDirective):
    """``.. fwsens-backends::``: the backend records and their options."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        container = nodes.container()
        self.state.nested_parse(StringList(backend_rst(), source="fwsens-backends"), self.content_offset, container)
        return list(container.children)


def _visit_math(self: Any, node: Any) -> None:
    """Inline math as MathML, converted at build time: the pages need no script or network to show it."""
    self.body.append(math_html(node.astext(), display=False))
    raise nodes.SkipNode


def _visit_displaymath(self: Any, node: Any) -> None:
    number = f'<span class="eqno">({node["number"]})</span>' if node.get("number") else ""
    self.body.append(f'<div class="math-block">{number}{math_html(node.astext(), display=True)}</div>')
    raise nodes.SkipNode


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("fwsens-backends", BackendsDirective)
    app.add_html_math_renderer("mathml", (_visit_math, None), (_visit_displaymath, None))
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
