"""The ``sfrj`` command line: this dispatcher, one module per command group (``plant``,
``table``, ``campaign``, ``results``, ``plot``, ``bench``), the output contract in ``_output``.

Contract (docs/contracts.md §2): ``--json`` prints one JSON object as the last line of stdout; exit 0 on
success, 1 when a check fails, 2 on bad input with one line naming the field and its allowed
range (no traceback). A damaged table file is bad input (2); a failed write (disk full, unwritable
file) or a run whose workers kept dying is one line and exit 1.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ._output import emit_json, exit_code

#: command-group modules of this package; each defines ``register(subparsers)`` adding parsers
#: whose ``func(args) -> int`` runs the command.
GROUPS = ("plant", "table", "campaign", "results", "plot", "bench")


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 (argparse's own code too)."""

    def error(self, message):  # noqa: D401
        sys.stderr.write(f"sfrj: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sfrj", description="sfrj-mc: SFRJ thrust regulation engine")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in GROUPS:
        importlib.import_module(f"campaigns.cli.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        rc = exit_code(exc)
        if rc is None:
            raise
        sys.stderr.write(f"sfrj: error: {' '.join(str(exc).split())}\n")
        return rc


__all__ = ["build_parser", "emit_json", "main"]
