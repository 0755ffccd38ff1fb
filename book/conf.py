"""Sphinx configuration of the course as a book: `make book` (see the Makefile) builds build/book/.

The source folder is the repository root (`sphinx-build -c book . build/book`) so that the notebooks are read
where they live and run in notebooks/, as nbval runs them (their paths are ../data/...); only book/index.md
and notebooks/*.ipynb are pages. myst-nb executes every notebook once per build, top to bottom (the
environment's TSMASK_FAST decides fast mode); a cell that raises fails the build. Equations are typeset by
MathJax 3 served from the book's own _static/ folder (the sphinx-mathjax-offline package ships it): the book
fetches nothing from the network. The 3D replays the notebooks write under data/cache/ are copied into the
book's replays/ folder with a page that lists them (replays/index.html), linked from the contents page.
"""

from __future__ import annotations

import html
import os
import re
import shutil
import time
from pathlib import Path

from docutils import nodes

from tsmask_lite.utils.runtime import fast_mode

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / "data" / "cache"

project = "tsmask_lite: TS-Mask VLA on a laptop CPU"
author = "the tsmask_lite contributors"
copyright = "the tsmask_lite contributors, MIT licence"

extensions = ["myst_nb", "sphinx.ext.mathjax", "sphinx-mathjax-offline"]

root_doc = "book/index"
include_patterns = ["book/index.md", "notebooks/*.ipynb"]
# Everything else in the repository root is pruned, not walked (.venv alone holds some 100,000 files).
exclude_patterns = sorted(p.name for p in ROOT.iterdir() if p.name not in ("book", "notebooks"))
exclude_patterns += ["notebooks/text", "**/.ipynb_checkpoints"]

# Markdown cells write $...$ and $$...$$.
myst_enable_extensions = ["dollarmath", "amsmath"]
# $$...$$ also inside a paragraph (notebook 03 opens one on the line after its text, as Jupyter allows).
myst_dmath_double_inline = True
myst_heading_anchors = 3

# Execute each notebook in its own folder, every build (the Makefile passes -E, a fresh environment, so a
# change of TSMASK_FAST is never served stale); the longest cell of a full-size run takes a few minutes.
nb_execution_mode = "force"
nb_execution_in_temp = False
nb_execution_timeout = int(os.environ.get("BOOK_CELL_TIMEOUT", "1800"))
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True

# MathJax 3.2.2 from _static/mathjax/ (copied there by sphinx-mathjax-offline), never a CDN.
mathjax_path = "mathjax/tex-chtml.js"

html_theme = "sphinx_book_theme"
html_title = "tsmask_lite" + (" (fast mode)" if fast_mode() else "")
html_extra_path = ["extra"]          # index.html at the root: a redirect to the contents page
html_theme_options = {
    "show_navbar_depth": 1,
    "show_toc_level": 2,
    "use_download_button": True,
    "home_page_in_toc": True,
}
html_last_updated_fmt = None
html_show_sourcelink = False

_started = time.time()


def _copy_replays(app, exception) -> None:
    """Copy the replay pages this build's notebooks wrote under data/cache/ into replays/, with a list page."""
    if exception is not None or app.builder.format != "html":
        return
    out = Path(app.outdir) / "replays"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    written = sorted(p for p in CACHE.rglob("*.html") if p.stat().st_mtime >= _started - 1) if CACHE.is_dir() else []
    rows = []
    for page in written:
        name = "__".join(page.relative_to(CACHE).parts)
        shutil.copy2(page, out / name)
        rows.append(f'<li><a href="{html.escape(name)}">{html.escape(name)}</a> '
                    f'(from data/cache/{html.escape(page.relative_to(CACHE).as_posix())}, '
                    f'{page.stat().st_size / 1e6:.1f} MB)</li>')
    body = "\n".join(rows) or "<li>none: no notebook wrote a replay in this build</li>"
    (out / "index.html").write_text(
        '<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>3D replays</title></head>\n'
        '<body style="font-family: sans-serif; max-width: 48em; margin: 2em auto">\n'
        '<h1>3D replays</h1>\n<p>Self-contained viser pages that the notebooks (05, 07 and 08) wrote while this book '
        'was built; each opens in the browser without a server. '
        '<a href="../book/index.html">Back to the contents</a>.</p>\n'
        f"<ul>\n{body}\n</ul>\n</body></html>\n", encoding="utf-8")


# matplotlib's animation widget (`to_jshtml()`, notebooks 05 and 07) links Font Awesome 4 from a CDN for its
# buttons; the theme's own Font Awesome, served from _static/, draws the same icons.
_CDN_STYLESHEET = re.compile(r'<link\s[^>]*href="(?:https?:)?//[^"]*font-awesome[^"]*"[^>]*>\s*')


def _drop_cdn_stylesheets(app, doctree, docname) -> None:
    for node in list(doctree.findall(nodes.raw)):
        if "html" in node.get("format", "").split() and _CDN_STYLESHEET.search(node.astext()):
            node.replace(node[0], nodes.Text(_CDN_STYLESHEET.sub("", node.astext())))


def setup(app):
    app.connect("doctree-resolved", _drop_cdn_stylesheets)
    app.connect("build-finished", _copy_replays)
