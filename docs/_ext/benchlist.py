"""Sphinx extension: ``.. benchmark-scripts::`` lists ``benchmarks/*.py`` with their summaries.

Each script's module docstring's first sentence, read without importing the script, so a new
benchmark appears on the page by itself.
"""

import ast
import pathlib

BENCHMARKS = pathlib.Path(__file__).resolve().parents[2] / "benchmarks"


def Scripts():
    """``(file name, summary)`` of every benchmark script, sorted by name.

    Returns
    -------
    list of (str, str)
    """
    out = []
    for path in sorted(BENCHMARKS.glob("*.py")):
        if path.name.startswith("_"):
            continue
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
        first = " ".join(doc.split("\n\n", 1)[0].split())
        out.append((path.name, first))
    return out


def _Directive():
    from docutils import nodes
    from docutils.parsers.rst import Directive

    class BenchmarkScripts(Directive):
        has_content = False

        def run(self):
            from docutils.statemachine import StringList

            lines = StringList()
            for name, summary in Scripts():
                text = f"- ``benchmarks/{name}``" + (f": {summary}" if summary else "")
                lines.append(text, "<benchmark-scripts>")
            box = nodes.container()
            self.state.nested_parse(lines, self.content_offset, box)
            return box.children

    return BenchmarkScripts


def setup(app):
    app.add_directive("benchmark-scripts", _Directive())
    return {"parallel_read_safe": True, "parallel_write_safe": True}
