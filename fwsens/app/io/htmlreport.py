"""The report's Markdown as one self-contained HTML document a reviewer can share (issue 12).

The document needs nothing but itself: math is MathML (rendered natively by current browsers, no script, no
network), every image is a ``data:`` URI, and a Content-Security-Policy forbids loading anything from outside.
Links to other local files (CSV tables, a replay's folder) stay relative: they are data next to the report, not
part of it.

The Markdown is CommonMark with GitHub's tables, parsed by markdown-it-py; math is its ``dollarmath`` plugin
(mdit-py-plugins), so the same text reads well on GitHub, which renders the math itself:

- display math is a block between two lines of ``$$``; it may hold LaTeX ``%`` comments and several
  ``equation``/``align`` environments, each becomes its own formula;
- inline math is ``$...$``, the opening ``$`` followed and the closing ``$`` preceded by a non-space, neither
  touching a digit outside, so ``$5 and $10`` stays text; ``\\$`` is a literal dollar;
- code spans and code blocks are never math, nor is an image's alt text (it stays the LaTeX source).
"""

from __future__ import annotations

import base64
import html
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from pathlib import Path
from urllib.parse import unquote

from latex2mathml.converter import convert
from markdown_it import MarkdownIt
from markdown_it.rules_core import StateCore
from markdown_it.token import Token
from markdown_it.utils import EnvType, OptionsDict
from mdit_py_plugins.dollarmath import dollarmath_plugin

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; base-uri 'none'; form-action 'none'"

IMAGE_TYPES = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
               ".gif": "image/gif", ".webp": "image/webp"}

STYLE = """
html{color:#111;background:#fff}
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;max-width:72em;
margin:2em auto;padding:0 1em;line-height:1.45}
h1,h2,h3{line-height:1.2}
h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.8em}
.table-wrap{overflow-x:auto;margin:1em 0}
table{border-collapse:collapse}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f2f2f2}
img{max-width:100%;height:auto}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto}
code{font-family:"DejaVu Sans Mono",Menlo,Consolas,monospace;font-size:.92em}
.math-display{overflow-x:auto;overflow-y:hidden;margin:1em 0}
math[display=block]{margin:.6em 0}
mtd[columnalign=left]{text-align:left}
mtd[columnalign=right]{text-align:right}
mtable[displaystyle=true]>mtr>mtd[columnalign=right]{padding-right:0}
mtable[displaystyle=true]>mtr>mtd[columnalign=left]{padding-left:0}
details.tex summary{cursor:pointer;color:#555;font-size:.9em}
blockquote{margin:1em 0;padding:.4em 1em;border-left:4px solid #ccc;color:#333}
blockquote.warning{border:2px solid #b71c1c;border-left-width:8px;background:#fdecea;color:#111}
.note{color:#7a1212;background:#fff4e5;border:1px dashed #b36b00;padding:.1em .4em}
@media print{
body{max-width:none;margin:0;padding:0}
.table-wrap,.math-display,pre{overflow:visible}
pre{white-space:pre-wrap}
details.tex{display:none}
h1,h2,h3{break-after:avoid}
img,tr,math,blockquote{break-inside:avoid}
a{color:inherit}
blockquote.warning,.note{-webkit-print-color-adjust:exact;print-color-adjust:exact}
}
""".strip()


def render(markdown_text: str, base: Path, *, title: str) -> str:
    """One self-contained HTML document from the report's Markdown.

    Parameters
    ----------
    markdown_text : str
        The report (tables and fenced code as on GitHub; raw HTML is shown as text). Math as described in the
        module docstring: ``$$`` lines around display math, ``$...$`` inline.
    base : Path
        The folder relative image paths are read from (the folder of report.md).
    title : str
        The document's ``<title>``.

    Returns
    -------
    str
        The HTML: math as MathML with its LaTeX kept as an ``application/x-tex`` annotation, images as ``data:``
        URIs, a visible note in place of a missing image or of a formula that could not be converted (its LaTeX is
        shown instead), nothing loaded from outside. The same input gives the same bytes.

    Examples
    --------
    >>> from pathlib import Path
    >>> from fwsens.app.io.htmlreport import render
    >>> page = render("Yaw rate $r_{1}$ of d<state>_d<parameter>, $5 each.", Path("."), title="demo")
    >>> "<msub><mi>r</mi>" in page, "d&lt;state&gt;_d&lt;parameter&gt;, $5 each." in page
    (True, True)
    >>> page == render("Yaw rate $r_{1}$ of d<state>_d<parameter>, $5 each.", Path("."), title="demo")
    True
    """
    return prepare(markdown_text, title=title).html(base)


class Page:
    """The HTML of a report before its images are read (:func:`prepare`); :meth:`html` embeds them."""

    def __init__(self, body: str, title: str) -> None:
        self._body, self._title = body, title

    def html(self, base: Path) -> str:
        """The document, every image read from ``base`` now (:func:`render`)."""
        body = _embed_images(self._body, base)
        return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
                f"<meta http-equiv=\"Content-Security-Policy\" content=\"{CSP}\">\n"
                "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
                f"<title>{html.escape(self._title)}</title>\n<style>\n{STYLE}\n</style>\n</head>\n<body>\n"
                f"{body}\n</body>\n</html>\n")


def prepare(markdown_text: str, *, title: str) -> Page:
    """Everything of :func:`render` but reading the images: the Markdown converted while its figures are still
    being drawn. ``prepare(text, title=t).html(base) == render(text, base, title=t)``."""
    body = _MARKDOWN.render(markdown_text).rstrip("\n")
    # before the images: the tables and warnings it marks are the same with them (base64 holds no '<')
    return Page(_decorate(body), title)


# ---- Markdown: CommonMark, tables, math ----------------------------------------------------------------------

def _render_inline_math(self: object, tokens: Sequence[Token], idx: int, options: OptionsDict, env: EnvType) -> str:
    return _inline_html(tokens[idx].content)


def _render_display_math(self: object, tokens: Sequence[Token], idx: int, options: OptionsDict, env: EnvType) -> str:
    return _display_html(tokens[idx].content) + "\n"


def _alt_text_keeps_latex(state: StateCore) -> None:
    """An image's alt text is plain text: a formula in it stays its source (``$r$``), not dropped."""
    for block in state.tokens:
        for token in block.children or ():
            if token.type == "image":
                for child in token.children or ():
                    if child.type == "math_inline":
                        child.type, child.content = "text", f"${child.content}$"


def _markdown_it() -> MarkdownIt:
    # html off: raw HTML is text, so `d<state>_d<parameter>` is escaped like every `<` outside the syntax
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    md.use(dollarmath_plugin, allow_labels=False, allow_space=False, allow_digits=False)
    md.add_render_rule("math_inline", _render_inline_math)
    md.add_render_rule("math_block", _render_display_math)
    md.core.ruler.push("alt_text_keeps_latex", _alt_text_keeps_latex)
    return md


_MARKDOWN = _markdown_it()


# ---- math: LaTeX to MathML ------------------------------------------------------------------------------------

_DISPLAY_ENVS = {"equation", "equation*", "align", "align*", "gather", "gather*", "displaymath"}
_ENV = re.compile(r"\\(begin|end)\{([^{}]*)\}")


class _Unconvertible(ValueError):
    pass


def _strip_comments(tex: str) -> str:
    lines = (re.sub(r"(?<!\\)%.*", "", line) for line in tex.split("\n"))
    return "\n".join(line for line in lines if line.strip())


def _display_pieces(tex: str) -> Iterator[str]:
    """The top-level display environments of a ``$$`` block and the text between them, each one formula."""
    depth, start, pos = 0, 0, 0
    for m in _ENV.finditer(tex):
        if m.group(1) == "begin":
            if depth == 0 and m.group(2) in _DISPLAY_ENVS:
                if tex[pos:m.start()].strip():
                    yield tex[pos:m.start()].strip()
                start = m.start()
                depth = 1
            elif depth:
                depth += 1
        elif depth:
            depth -= 1
            if depth == 0:
                yield tex[start:m.end()].strip()
                pos = m.end()
    if tex[pos:].strip() or depth:
        yield tex[start if depth else pos:].strip()


def _normalise(tex: str) -> str:
    """LaTeX that latex2mathml converts as a reader expects: no labels, no equation numbers, no linebreak="newline"
    (MathML Core ignores it)."""
    tex = re.sub(r"\\(label|tag\*?)\{[^{}]*\}|\\nonumber\b|\\notag\b", "", tex)
    m = re.fullmatch(r"\\begin\{(equation\*?|displaymath)\}(.*)\\end\{\1\}", tex.strip(), re.S)
    if m:
        tex = m.group(2)
    tex = re.sub(r"\\(begin|end)\{align\}", r"\\\1{align*}", tex)  # numbers would restart in every formula
    tex = re.sub(r"\\(begin|end)\{aligned\}", r"\\\1{split}", tex)  # latex2mathml has split, not aligned
    tex = re.sub(r"\\begin\{gather\*?\}", r"\\begin{array}{c}", tex)
    tex = re.sub(r"\\end\{gather\*?\}", r"\\end{array}", tex)
    depth = 0
    for m in re.finditer(r"\\begin\{|\\end\{|\\\\", tex):
        depth += {"\\begin{": 1, "\\end{": -1}.get(m.group(0), 0)
        if depth == 0 and m.group(0) == "\\\\":
            return "\\begin{array}{c}" + tex + "\\end{array}"  # rows outside an environment
    return tex


def _mathml(tex: str, display: bool) -> str:
    """``<math>`` of one formula with its source as annotation; raises _Unconvertible."""
    try:
        out = convert(_normalise(tex), display="block" if display else "inline")
        root = ET.fromstring(out)
    except Exception as e:  # latex2mathml raises many types; any of them means this formula only
        raise _Unconvertible(f"{type(e).__name__}: {e}".rstrip(": ")) from e
    unknown = sorted({el.text for el in root.iter() if el.tag.endswith(("}mi", "}mo"))
                      and el.text and el.text.startswith("\\") and len(el.text) > 1})
    if unknown:  # latex2mathml passes an unknown command through as text
        raise _Unconvertible("unknown command " + ", ".join(unknown))
    inner = re.fullmatch(r"<math[^>]*>(.*)</math>", out, re.S)
    if inner is None:
        raise _Unconvertible("unexpected converter output")
    content = inner.group(1) if len(root) == 1 else f"<mrow>{inner.group(1)}</mrow>"
    mode = ' display="block"' if display else ""
    return (f"<math{mode}><semantics>{content}<annotation encoding=\"application/x-tex\">"
            f"{html.escape(tex, quote=False)}</annotation></semantics></math>")


def _display_html(tex: str) -> str:
    parts = []
    for piece in _display_pieces(_strip_comments(tex)):
        try:
            parts.append(_mathml(piece, True))
        except _Unconvertible as e:
            parts.append(f'<p class="note">This formula could not be converted to MathML ({html.escape(str(e))}); '
                         f"its LaTeX source:</p>\n<pre>{html.escape(piece)}</pre>")
    source = html.escape(tex.strip("\n"))
    return ('<div class="math-display">\n' + "\n".join(parts) + "\n</div>\n"
            f'<details class="tex"><summary>LaTeX source</summary><pre>{source}</pre></details>')


def _inline_html(tex: str) -> str:
    try:
        return _mathml(tex, False)
    except _Unconvertible as e:
        return (f"<code>{html.escape('$' + tex + '$')}</code>"
                f' <span class="note">(formula not converted: {html.escape(str(e))})</span>')


def math_html(tex: str, *, display: bool) -> str:
    """HTML of one formula as the report shows it: MathML through latex2mathml, which a browser lays out with no
    script, style sheet, font or network; a formula it cannot convert shows its LaTeX source with a note. Also
    the documentation's math renderer (``docs/_ext/fwsens_docs.py``)."""
    return _display_html(tex) if display else _inline_html(tex)


# ---- images, tables, warnings ---------------------------------------------------------------------------------

def _embed_images(body: str, base: Path) -> str:
    def embed(m: re.Match[str]) -> str:
        tag = m.group(0)
        src_m = re.search(r'\ssrc="([^"]*)"', tag)
        alt_m = re.search(r'\salt="([^"]*)"', tag)
        if src_m is None:
            return tag
        src, alt = html.unescape(src_m.group(1)), html.unescape(alt_m.group(1)) if alt_m else ""
        what = f" ({alt})" if alt else ""
        if src.startswith("data:"):
            return tag
        if re.match(r"[A-Za-z][A-Za-z0-9+.-]*:", src):
            return f'<span class="note">External image not embedded: {html.escape(src)}{html.escape(what)}</span>'
        path = base / unquote(src.split("#")[0].split("?")[0])
        mime = IMAGE_TYPES.get(path.suffix.lower())
        if mime is None or not path.is_file():
            reason = "missing image" if mime else "image of an unknown type, not embedded"
            return f'<span class="note">{reason.capitalize()}: {html.escape(src)}{html.escape(what)}</span>'
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return tag.replace(src_m.group(0), f' src="data:{mime};base64,{data}"')

    return re.sub(r"<img\b[^>]*>", embed, body)


def _decorate(body: str) -> str:
    body = re.sub(r"<table>.*?</table>", lambda m: f'<div class="table-wrap">\n{m.group(0)}\n</div>', body,
                  flags=re.S)
    # the report marks a replay with `> **This is not the corrected analysis.** ...`
    return re.sub(r"<blockquote>(\s*<p><strong>)", r'<blockquote class="warning">\1', body)


__all__ = ["render", "prepare", "Page"]
