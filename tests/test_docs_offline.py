"""The documentation shows its equations without a network (issue 26, item 4): the math is converted to MathML
when the docs are built, by the renderer docs/conf.py selects, so no page loads MathJax from a CDN."""

from __future__ import annotations

import ast
import sys

import pytest

from tests.support import ROOT

pytest.importorskip("sphinx")


def _conf_value(name: str):
    tree = ast.parse((ROOT / "docs" / "conf.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    return None


def test_a_page_built_with_the_docs_math_renderer_has_mathml_and_no_script(tmp_path, monkeypatch):
    from sphinx.application import Sphinx

    src = tmp_path / "src"
    src.mkdir()
    renderer = _conf_value("html_math_renderer")
    (src / "conf.py").write_text(f"extensions = ['fwsens_docs']\nhtml_math_renderer = {renderer!r}\n")
    (src / "index.rst").write_text("Title\n=====\n\nInline :math:`a_y = V (\\dot\\beta + r)`.\n\n"
                                   ".. math::\n\n   G(j\\omega) = C (j\\omega I - A)^{-1} B\n")
    monkeypatch.syspath_prepend(str(ROOT / "docs" / "_ext"))
    app = Sphinx(str(src), str(src), str(tmp_path / "out"), str(tmp_path / "doctrees"), "html",
                 status=None, warning=sys.stderr, freshenv=True, warningiserror=True)
    app.build()
    html = (tmp_path / "out" / "index.html").read_text()
    assert html.count("<math") == 2, html[:500]
    assert "mathjax" not in html.lower() and "cdn." not in html.lower()
