"""MkDocs hooks: the command-line page is generated from the argparse parsers themselves, and
the Sphinx roles of the docstrings are rendered as code.

``docs/cli.md`` holds the marker ``<!-- cli-help -->``; it is replaced by one section per
``auv-formation`` command with that command's ``--help`` (``format_help()``), so the page and
the command line cannot disagree. ``docs/api/simulation.md``'s ``<!-- packed-rows -->`` is
replaced in the same way by the tables of the packed parameter rows.

The docstrings that mkdocstrings renders (the env pages, ``docs/api/``) cite other objects in
Sphinx's form, ``:class:`~auv_formation_env.scenario.Scenario```, which Markdown shows as
``:class:`` followed by code; :func:`on_page_content` drops the role and, as Sphinx does for a
leading ``~``, the path.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- cli-help -->"
#: replaced by the tables of the packed parameter rows (``core.PARAM_ROWS``), from the code
ROWS_MARKER = "<!-- packed-rows -->"
#: a Sphinx role as rendered from a docstring: ``:class:<code>~a.b.C</code>``
ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):<code>(~?)([^<]*)</code>")


def _parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from auv_formation_env.cli import build_parser
    from baselines import benchmark, evaluate, train

    top = build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    own = {
        "train": train.build_parser("auv-formation train"),
        "evaluate": evaluate.build_parser("auv-formation evaluate"),
        "benchmark": benchmark.build_parser("auv-formation benchmark"),
    }
    out = [("auv-formation", top)]
    for name, parser in sub.choices.items():
        out.append((f"auv-formation {name}", own.get(name, parser)))
    return out


def cli_markdown() -> str:
    """One section per command: its one-line summary and its ``--help``."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: fix the width
    try:
        parts = []
        for name, parser in _parsers():
            parts.append(f"## `{name}`\n\n```text\n{parser.format_help().rstrip()}\n```\n")
        return "\n".join(parts)
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def rows_markdown() -> str:
    """One section per packed parameter row: its fields' columns, units and meanings."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from auv_formation_env.core import PARAM_ROWS

    parts = []
    for name, row in PARAM_ROWS.items():
        parts.append(f"### `{name}` ({row.width} columns)\n\n{row.table()}\n")
    return "\n".join(parts)


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 - hook signature
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, cli_markdown())
    if ROWS_MARKER in markdown:
        markdown = markdown.replace(ROWS_MARKER, rows_markdown())
    return markdown


def _role(m: re.Match) -> str:
    name = m.group(2)
    return f"<code>{name.rsplit('.', 1)[-1] if m.group(1) else name}</code>"


def on_page_content(html: str, page, config, files) -> str:  # noqa: ARG001 - hook signature
    return ROLE.sub(_role, html)
