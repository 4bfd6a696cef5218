"""Sphinx extension: ``.. cli-help::`` renders the ``--help`` of every command of the CLI.

It walks the argparse tree of :mod:`drake_stableinv.cli` (``drake-stableinv``, ``run``, each robot
of ``run``, ``demo``, ``study``) and writes each command's help text, formatted 100 columns wide,
under a heading naming the command, so the reference cannot drift from the parser.
"""

import argparse
import os


def Commands():
    """Every command of ``drake-stableinv`` with its help text, parents first.

    Returns
    -------
    list of (str, str)
        ``(command line, help text)``, e.g. ``("drake-stableinv run two-link", "usage: ...")``.
    """
    from drake_stableinv import cli

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps at the terminal width
    try:
        out = []
        _Walk(cli._MakeParser(), "drake-stableinv", out)
        return out
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def _Walk(parser, name, out):
    parser.prog = name
    out.append((name, parser.format_help()))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                _Walk(sub, f"{name} {sub_name}", out)


def _Directive():
    from docutils import nodes
    from docutils.parsers.rst import Directive

    class CliHelp(Directive):
        has_content = False

        def run(self):
            result = []
            for command, text in Commands():
                result.append(nodes.rubric("", "", nodes.literal(command, command)))
                block = nodes.literal_block(text, text)
                block["language"] = "text"
                result.append(block)
            return result

    return CliHelp


def setup(app):
    app.add_directive("cli-help", _Directive())
    return {"parallel_read_safe": True, "parallel_write_safe": True}
