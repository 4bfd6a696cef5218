"""Sphinx configuration of the drake-stableinv documentation (``bash scripts/docs.sh``).

The API reference is generated from the package (``_ext/apipages.py``); the notebooks
(``notebooks/*.py``, jupytext percent format) are converted to ``notebooks/*.ipynb`` here
(git-ignored) and executed by myst-nb in their short mode (``STABLEINV_SHORT=1``) with the inline
matplotlib backend, so their outputs and figures are rendered.  A notebook cell that raises fails
the build.
"""

import os
import pathlib
import sys

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(ROOT))  # the package of this checkout, before any installed copy

# The notebooks run in their short mode, their figures inline (a user's MPLBACKEND=Agg would hide
# them).  Set before anything imports matplotlib; the kernels inherit the environment.
os.environ["STABLEINV_SHORT"] = "1"
os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])


def _ConvertNotebooks():
    """``notebooks/NAME.py`` -> ``docs/notebooks/NAME.ipynb`` (rewritten only when changed)."""
    import apipages
    import jupytext

    out = DOCS / "notebooks"
    wanted = set()
    for src in sorted((ROOT / "notebooks").glob("*.py")):
        nb = jupytext.read(src)
        nb.metadata.setdefault("kernelspec", {"name": "python3", "display_name": "Python 3",
                                              "language": "python"})
        text = jupytext.writes(nb, fmt="ipynb")
        dst = out / (src.stem + ".ipynb")
        wanted.add(dst.name)
        if not dst.exists() or dst.read_text(encoding="utf-8") != text:
            apipages.WriteAtomically(str(dst), text)
    for stale in {p.name for p in out.glob("*.ipynb")} - wanted:
        (out / stale).unlink(missing_ok=True)


_ConvertNotebooks()

import drake_stableinv  # noqa: E402

project = "drake-stableinv"
author = "the drake-stableinv developers"
copyright = "2026, " + author  # noqa: A001
release = drake_stableinv.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
    "apipages",
    "clihelp",
    "benchlist",
]

exclude_patterns = ["_build", "CONVENTIONS.md", "**.ipynb_checkpoints", "jupyter_execute"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"

# autodoc / numpydoc: members are listed by the generated pages; numpydoc renders the sections.
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"  # the numpydoc Parameters sections carry the types and units
autodoc_inherit_docstrings = False
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_attributes_as_param_list = True

# MyST / myst-nb
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_execution_in_temp = True  # as the tests run them: a notebook cannot write into docs/
nb_merge_streams = True

html_theme = "furo"
html_title = f"drake-stableinv {release}"
html_static_path = []
html_show_sourcelink = False
