"""`make book`: the course as a static site, built in fast mode, checked in files and in a real browser.

One build (a module fixture: `make book` into a temporary folder, every notebook executed once by myst-nb in
fast mode, warnings as errors), then: every notebook is a page in the contents, in order, with previous/next
links; nothing is fetched from the network; the 3D replays the notebooks wrote are in the book and listed; and
headless Debian Chromium opens notebook 01's page, where the equations must be typeset by the book's own
MathJax (no raw $$...$$ or \\[...\\] text, no MathJax error) and the figures must have loaded (non-zero natural
size), and the page's screenshot must not be blank.
"""

import html
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import pytest

from tsmask_lite import COURSE_MAP

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb"))
CHROMIUM = shutil.which("chromium")
PAGE = "01_action_tokenizer"          # display and inline equations, several figures
HAVE_SPHINX = all(importlib.util.find_spec(m) for m in ("sphinx", "myst_nb", "sphinx_book_theme"))

pytestmark = pytest.mark.skipif(not HAVE_SPHINX and not os.environ.get("CI"),
                                reason="the `book` extra is not installed (make setup installs it)")

# Run in the page after it has loaded and MathJax has typeset it; leaves its findings as JSON in <pre id="probe">.
PROBE = """<script>
window.addEventListener("load", function () {
  function report(error) {
    var article = document.querySelector("article");
    var prose = article.cloneNode(true);
    prose.querySelectorAll("pre, code, script, style, iframe, mjx-container").forEach(function (n) { n.remove(); });
    var display = Array.from(article.querySelectorAll("div.math"));
    var result = {
      error: error || null,
      display: display.length,
      display_typeset: display.filter(function (d) {
        var c = d.querySelector("mjx-container");
        return c && c.getBoundingClientRect().width > 0 && c.getBoundingClientRect().height > 0;
      }).length,
      inline: article.querySelectorAll("span.math").length,
      inline_typeset: article.querySelectorAll("span.math mjx-container").length,
      errors: article.querySelectorAll("mjx-merror, [data-mjx-error], .katex-error").length,
      prose: prose.textContent,
      images: Array.from(article.querySelectorAll("img")).map(function (i) {
        return [i.getAttribute("src"), i.naturalWidth, i.naturalHeight];
      })
    };
    var out = document.createElement("pre");
    out.id = "probe";
    out.textContent = JSON.stringify(result);
    document.body.appendChild(out);
  }
  if (window.MathJax && MathJax.startup && MathJax.startup.promise) {
    MathJax.startup.promise.then(function () { report(null); }, function (e) { report("MathJax: " + e); });
  } else {
    report("MathJax did not load");
  }
});
</script>
"""


@pytest.fixture(scope="module")
def book(tmp_path_factory) -> Path:
    """`make book` in fast mode into a temporary folder, warnings as errors; the setup step is not rerun."""
    out = tmp_path_factory.mktemp("book") / "site"
    venv = Path(sys.prefix)
    env = {**os.environ, "TSMASK_FAST": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("MAKEFLAGS", None)
    command = ["make", "--no-print-directory", "-o", f"{venv}/.installed", "book", f"VENV={venv}",
               f"BOOK_DIR={out}", "BOOK_OPTS=-W --keep-going"]
    run = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=2400)
    assert run.returncode == 0, f"make book failed:\n{run.stdout[-6000:]}\n{run.stderr[-6000:]}"
    return out


def _html(book: Path, page: str) -> str:
    return (book / page).read_text(encoding="utf-8")


def test_every_notebook_is_a_chapter_in_order_with_previous_and_next(book):
    assert NOTEBOOKS == [name for name, _ in COURSE_MAP]             # every notebook, in the course's order
    assert 'url=book/index.html' in _html(book, "index.html"), "the site's index.html leads to the contents"
    contents = _html(book, "book/index.html")
    linked = re.findall(r'href="\.\./notebooks/(\d\d_\w+)\.html"', contents)
    assert list(dict.fromkeys(linked)) == NOTEBOOKS, f"the contents list {linked}, not the notebooks in order"
    for i, name in enumerate(NOTEBOOKS):
        page = _html(book, f"notebooks/{name}.html")
        assert "(fast mode)" in page, "built in fast mode, and the title says so"
        previous = re.search(r'<a class="left-prev"\s+href="([^"]+)"', page)
        following = re.search(r'<a class="right-next"\s+href="([^"]+)"', page)
        assert previous and previous.group(1) == ("../book/index.html" if i == 0 else f"{NOTEBOOKS[i - 1]}.html")
        if i + 1 < len(NOTEBOOKS):
            assert following and following.group(1) == f"{NOTEBOOKS[i + 1]}.html", f"{name}: no next link"
        assert 'class="cell_output' in page, f"{name}: no executed output on the page"


def test_the_book_fetches_nothing_from_the_network(book):
    pages = sorted(book.rglob("*.html"))
    for page in pages:
        text = page.read_text(encoding="utf-8", errors="replace")
        outside = re.findall(r'<(?:script|link|img|iframe)\b[^>]*\b(?:src|href)="((?:https?:)?//[^"]+)"', text)
        assert not outside, f"{page.relative_to(book)} loads {outside[:3]}"
    mathjax = re.search(r'<script[^>]+src="\.\./_static/(mathjax/[^"]+)"', _html(book, f"notebooks/{PAGE}.html"))
    assert mathjax and (book / "_static" / mathjax.group(1)).is_file(), "MathJax is served from the book itself"


def test_the_3d_replays_are_in_the_book(book):
    listing = _html(book, "replays/index.html")
    assert 'href="../replays/index.html"' in _html(book, "book/index.html"), "the contents link the replays"
    replays = re.findall(r'<li><a href="([^"]+\.html)">', listing)
    assert len(replays) >= 3, f"notebooks 05, 07 and 08 each write a replay; the list has {replays}"
    for name in replays:
        assert "__VISER_EMBED_DATA__" in _html(book, f"replays/{name}"), f"{name} is not a viser replay"
    for name in ("05_dm_control_tasks", "07_evaluate_and_view", "08_dm_control_own_tasks"):
        page = _html(book, f"notebooks/{name}.html")
        assert "<iframe srcdoc=" in page and "__VISER_EMBED_DATA__" in page, f"{name}: the embedded replay is missing"


def _chromium(*args: str, timeout: float) -> subprocess.CompletedProcess:
    command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--enable-unsafe-swiftshader", "--allow-file-access-from-files", f"--user-data-dir={tempfile.mkdtemp()}",
               *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=True)


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason="Debian chromium not installed (.ci/run installs it)")
def test_browser_renders_the_equations_and_the_figures(book, tmp_path):
    assert CHROMIUM, "CI must install Debian chromium for the browser test"
    page = (book / "notebooks" / f"{PAGE}.html").resolve()
    probe_page = page.with_name(f"_probe_{PAGE}.html")       # beside the page, so its relative links hold
    probe_page.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    # a loaded machine may not finish typesetting in the first virtual-time budget: up to three tries, each
    # with twice the budget of the one before
    result = None
    for attempt in range(3):
        budget = f"--virtual-time-budget={10000 * 2 ** attempt}"
        try:
            dom = _chromium(budget, "--dump-dom", probe_page.as_uri(), timeout=240).stdout
        except subprocess.TimeoutExpired:
            continue
        found = re.search(r'<pre id="probe"[^>]*>(.*?)</pre>', dom, re.S)     # the theme adds attributes to <pre>
        if found:
            result = json.loads(html.unescape(found.group(1)))
            break
    assert result is not None, "the page never finished loading and typesetting in the browser"
    assert result["error"] is None, result["error"]
    assert result["display"] >= 1 and result["display_typeset"] == result["display"], (
        f"{result['display_typeset']} of {result['display']} display equations typeset")
    assert result["inline"] >= 10 and result["inline_typeset"] == result["inline"], (
        f"{result['inline_typeset']} of {result['inline']} inline equations typeset")
    assert result["errors"] == 0, f"{result['errors']} MathJax errors on the page"
    prose = result["prose"]
    for raw in ("$$", "\\[", "\\(", "Math input error", "Math Processing Error", "ParseError"):
        assert raw not in prose, f"{raw!r} left in the page's text: math was not typeset"
    figures = [img for img in result["images"] if "_images/" in (img[0] or "")]
    assert len(figures) >= 3, f"expected the notebook's figures on the page, found {result['images']}"
    empty = [src for src, width, height in figures if not (width > 0 and height > 0)]
    assert not empty, f"figures that did not load: {empty}"

    shot = tmp_path / "page.png"
    _chromium("--virtual-time-budget=10000", "--window-size=1280,1600", f"--screenshot={shot}", page.as_uri(),
              timeout=240)
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (1600, 1280)
    grey = image.mean(-1)
    colours = len(set(map(tuple, image.reshape(-1, 3)[::7].tolist())))
    assert (grey < 200).mean() > 0.02 and grey.std() > 10 and colours > 64, (
        f"blank screenshot: {(grey < 200).mean():.3f} dark, std {grey.std():.1f}, {colours} colours")
