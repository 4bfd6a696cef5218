"""The documentation site: built with warnings as errors, complete, and rendered by a browser.

Slow (a full build executes every notebook: 1.5-3 min on 2 cores).  The site comes from
``STABLEINV_DOCS_HTML`` when set (``.ci/run`` points it at what ``bash scripts/docs.sh`` built),
else the module builds it into a temporary folder with the same ``sphinx-build`` flags as
``scripts/docs.sh`` (``-E -W --keep-going``: a warning fails the test).

The browser tests open pages in headless Chromium (Debian's ``chromium``,
``bash scripts/install_chromium.sh``; skipped with the reason when it is absent), with the flags
of ``tests/test_visualization.py``: a screenshot of the index and of the Chapter 5 page must not be
blank and must show the figure, and a probe script in the loaded page reports that its images
decoded, its stylesheets applied, and that the API page lists ``ComputeStableInverse`` linking to
its entry.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.test_docstrings import CollectProblems

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
#: ``scripts/docs.sh``'s flags (a full build, warnings are errors, all of them reported).
SPHINX_FLAGS = ["-b", "html", "-E", "-W", "--keep-going", "-j", "2"]
#: Notebooks that draw figures in their short mode (a new notebook only needs outputs).
FIGURE_NOTEBOOKS = ("ch4_robustness", "ch5_flexible_joint", "ch6_two_link", "ch7_space_robot",
                    "tutorial_your_own_system")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    given = os.environ.get("STABLEINV_DOCS_HTML")
    if given:
        path = Path(given).resolve()
        assert (path / "index.html").is_file(), f"STABLEINV_DOCS_HTML={given}: no index.html"
        return path
    out = tmp_path_factory.mktemp("docs")
    cmd = [sys.executable, "-m", "sphinx", *SPHINX_FLAGS, "-d", str(out / "doctrees"),
           str(ROOT / "docs"), str(out / "html")]
    env = dict(os.environ, DRAKE_DEPRECATION_RUNTIME_SEVERITY="error")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, "sphinx-build failed (warnings are errors):\n" + \
        (proc.stdout + proc.stderr)[-6000:]
    return out / "html"


def _Html(site, page):
    return (site / page).read_text(encoding="utf-8")


def test_every_page_is_built(site):
    for page in ("index.html", "getting_started.html", "cli.html", "benchmarks.html",
                 "api/index.html", "api/generated/drake_stableinv.html", "notebooks/index.html",
                 *(f"chapters/{c}.html" for c in ("index", "ch2_3", "ch4", "ch5", "ch6", "ch7")),
                 *(f"notebooks/{p.stem}.html" for p in (ROOT / "notebooks").glob("*.py"))):
        assert (site / page).is_file(), page
    cli = _Html(site, "cli.html")
    assert "usage: drake-stableinv run two-link" in cli and "--plan-only" in cli
    bench = _Html(site, "benchmarks.html")
    assert "benchmarks/bench_linear.py" in bench and "272x / 325x / 279x" in bench


def test_every_checked_public_name_has_an_entry(site):
    """Each name ``tests/test_docstrings.py`` checks has its object description on the page of
    its module (methods and properties under their class)."""
    import importlib

    missing = []
    pages = {}
    for key in CollectProblems():
        mod, qualname = key.split(":")
        parts = qualname.split(".")
        if parts[0].endswith("[None]"):  # a TemplateSystem: its docstring is the default
            template = parts[0][: -len("[None]")]  # instantiation's, under its public name
            module = importlib.import_module(mod)
            default = [n for n in getattr(module, "__all__", vars(module))
                       if getattr(module, n, None) is getattr(module, template)[None]]
            assert default, f"{key}: the default instantiation has no public name"
            parts = [default[0]] + parts[1:]
        html = pages.get(mod) or pages.setdefault(
            mod, _Html(site, f"api/generated/{mod}.html"))
        if f'id="{mod}.{".".join(parts)}"' not in html:
            missing.append(key)
    assert not missing, f"{len(missing)} names without an entry: {missing[:20]}"


def test_notebook_pages_have_outputs_and_no_errors(site):
    for path in sorted((ROOT / "notebooks").glob("*.py")):
        html = _Html(site, f"notebooks/{path.stem}.html")
        assert html.count('class="cell_output') >= 2, path.stem
        assert "Traceback" not in html and "output traceback" not in html, path.stem
        images = re.findall(r'<img [^>]*src="(\.\./_images/[^"]+\.png)"', html)
        if path.stem in FIGURE_NOTEBOOKS:
            assert images, f"{path.stem}: no figure rendered"
        for src in images:
            assert (site / "notebooks" / src).resolve().stat().st_size > 5000, src
    assert "STABLEINV_SHORT" in _Html(site, "notebooks/index.html")


# --------------------------------------------------------------------------------------------
# Headless Chromium
# --------------------------------------------------------------------------------------------


def _Chromium():
    for candidate in ("/usr/bin/chromium", shutil.which("chromium")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


CHROMIUM = _Chromium()
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless Chromium not found at /usr/bin/chromium (install Debian's chromium package: "
    "bash scripts/install_chromium.sh)")


def _RunChromium(tmp_path, url, *extra, size=(1200, 1600)):
    """Run headless Chromium on ``url`` (60 s bound, its process group killed on timeout);
    returns stdout."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
           "--disable-quic", "--no-first-run", "--disable-background-networking",
           "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chromium-profile'}",
           f"--window-size={size[0]},{size[1]}", "--hide-scrollbars",
           "--virtual-time-budget=5000", *extra, url]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail("headless Chromium did not finish within 60 s")
    assert proc.returncode == 0, err.decode(errors="replace")[-2000:]
    return out.decode(errors="replace")


@pytest.fixture(scope="module")
def browsed(site, tmp_path_factory):
    """A copy of the site (the probes are written beside the pages they load)."""
    copy = tmp_path_factory.mktemp("browsed") / "html"
    shutil.copytree(site, copy)
    return copy


def _Screenshot(tmp_path, page):
    from PIL import Image

    png = tmp_path / (page.parent.name + "_" + page.stem + ".png")
    _RunChromium(tmp_path, page.as_uri(),
                 f"--screenshot={png}")
    assert png.is_file() and png.stat().st_size > 0
    return np.asarray(Image.open(png).convert("RGB")).astype(float)


def _CheckRendered(img):
    """Not blank: text and a matplotlib figure (its default blue and orange lines) are drawn."""
    assert img.shape == (1600, 1200, 3)
    assert img.var() > 200.0, "the screenshot is blank"
    gray = img.mean(axis=2)
    ink = np.count_nonzero(gray < 100) / gray.size  # dark text
    assert ink > 0.005, f"almost no text drawn ({ink:.4f} of the pixels)"
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = np.count_nonzero((abs(r - 31) < 40) & (abs(g - 119) < 40) & (abs(b - 180) < 40))
    orange = np.count_nonzero((r > 220) & (abs(g - 127) < 40) & (b < 60))
    assert blue > 300 and orange > 100, f"no figure drawn (blue {blue}, orange {orange} pixels)"


@needs_chromium
def test_index_renders_in_headless_chromium(browsed, tmp_path):
    _CheckRendered(_Screenshot(tmp_path, browsed / "index.html"))


@needs_chromium
def test_chapter_page_renders_in_headless_chromium(browsed, tmp_path):
    _CheckRendered(_Screenshot(tmp_path, browsed / "chapters" / "ch5.html"))


_PROBE = """
<script>
window.addEventListener("load", function () {
  var imgs = Array.from(document.images);
  var out = {
    title: document.title,
    images: imgs.length,
    decoded: imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length,
    sheets: document.styleSheets.length,
    fontStack: getComputedStyle(document.body).getPropertyValue("--font-stack").trim(),
    links: Array.from(document.querySelectorAll("a")).map(function (a) {
      return [a.textContent.trim(), a.getAttribute("href") || ""]; }),
    ids: Array.from(document.querySelectorAll("dt[id]")).map(function (d) {
      return [d.id, d.textContent.replace(/\\s+/g, " ").trim()]; }),
    tables: document.querySelectorAll("table").length,
  };
  var pre = document.createElement("pre");
  pre.id = "stableinv-probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""


def _Probe(tmp_path, page):
    """The probe's report of ``page`` (a path in the copied site) as loaded by Chromium."""
    probe = page.with_name("_probe_" + page.name)
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", _PROBE + "</body>"),
                     encoding="utf-8")
    dom = _RunChromium(tmp_path, probe.as_uri(), "--dump-dom")
    found = re.search(r'<pre id="stableinv-probe">(.*?)</pre>', dom, re.S)
    assert found, f"the probe script did not report on {page.name}"
    return json.loads(found.group(1).replace("&quot;", '"').replace("&lt;", "<")
                      .replace("&gt;", ">").replace("&amp;", "&"))


@needs_chromium
def test_pages_load_their_images_and_styles(browsed, tmp_path):
    for page, title in ((browsed / "index.html", "drake-stableinv"),
                        (browsed / "chapters" / "ch5.html", "Chapter 5")):
        out = _Probe(tmp_path, page)
        assert out["title"].startswith(title), out["title"]
        assert out["images"] >= 1 and out["decoded"] == out["images"], out
        assert out["sheets"] >= 2 and out["fontStack"], out  # the theme's CSS applied
        assert out["tables"] >= 1


@needs_chromium
def test_api_page_lists_ComputeStableInverse(browsed, tmp_path):
    out = _Probe(tmp_path, browsed / "api" / "generated" / "drake_stableinv.html")
    target = "drake_stableinv.inversion.api.html#drake_stableinv.inversion.api.ComputeStableInverse"
    assert ["ComputeStableInverse", target] in out["links"], \
        [link for link in out["links"] if "Compute" in link[0]]
    # the package docstring's :func:`ComputeStableInverse` (a re-export) links there too
    assert ["ComputeStableInverse()", target] in out["links"]
    entry = _Probe(tmp_path, browsed / "api" / "generated" / "drake_stableinv.inversion.api.html")
    ids = dict(entry["ids"])
    sig = ids["drake_stableinv.inversion.api.ComputeStableInverse"]
    assert sig.startswith("drake_stableinv.inversion.api.ComputeStableInverse(system, y_d, *,"), sig
