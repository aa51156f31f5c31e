"""Sphinx configuration of the fwsens documentation (``make docs``).

The API reference is generated from the docstrings (autodoc + numpydoc); the
user guide is MyST-NB text notebooks (``guide/*.md``) that are executed on every
build, so every figure and printed number in the HTML comes from the build.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))  # the local extension fwsens_docs (backend option tables)

import fwsens  # noqa: E402  (after the path set-up)

project = "fwsens"
author = "The fwsens developers"
copyright = "the fwsens developers"  # noqa: A001  (Sphinx's name)
release = fwsens.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
    "fwsens_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
exclude_patterns = ["_build", "jupyter_execute", "**.ipynb_checkpoints", "guide/models"]
root_doc = "index"

# -- API reference -----------------------------------------------------------------------------------------
# The API pages list their objects explicitly (api/*.rst); autosummary only draws the summary tables, it
# writes no stub files into the source tree.
autosummary_generate = False
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
# the aliases of the annotations, not their expansions (numpy's ArrayLike is a union of a dozen types)
autodoc_type_aliases = {"ArrayLike": "numpy.typing.ArrayLike", "ParamsLike": "fwsens.model.core.ParamsLike"}
python_maximum_signature_line_length = 88  # longer signatures get one parameter per line
# numpydoc's per-class "Methods"/"Attributes" tables would need one stub page per member; the pages
# document the members in place instead.
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

# -- executed guide ----------------------------------------------------------------------------------------
nb_execution_mode = "force"  # every build runs every example: nothing in the guide is stale
nb_execution_timeout = 120  # per cell
nb_execution_raise_on_error = True  # a failing example fails the build
nb_execution_show_tb = True
nb_execution_in_temp = False  # cells run in the page's folder (docs/guide); outputs go to temporary dirs
nb_merge_streams = True
nb_render_markdown_format = "myst"  # Markdown outputs (report sections) keep their tables
# The examples run in a Jupyter kernel of this interpreter (the one Sphinx runs in, with fwsens installed),
# whatever `python` on PATH is: a kernel spec named python3 in a directory Jupyter searches first.
_jupyter = DOCS / "_build" / "jupyter"
(_jupyter / "kernels" / "python3").mkdir(parents=True, exist_ok=True)
(_jupyter / "kernels" / "python3" / "kernel.json").write_text(json.dumps({
    "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
    "display_name": "Python 3 (fwsens docs)",
    "language": "python",
}))
os.environ["JUPYTER_PATH"] = os.pathsep.join(filter(None, [str(_jupyter), os.environ.get("JUPYTER_PATH")]))

myst_enable_extensions = ["colon_fence", "dollarmath", "amsmath", "deflist"]
# math as MathML, converted at build time (fwsens_docs: latex2mathml, as report.html): no MathJax from a CDN, so
# the pages show their equations offline and behind a proxy
html_math_renderer = "mathml"
myst_heading_anchors = 3

# -- HTML --------------------------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"fwsens {release}"
html_static_path = ["_static"]
html_css_files = ["fwsens.css"]
pygments_style = "sphinx"
