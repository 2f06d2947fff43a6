"""The ``sfrj`` command line: one dispatcher, one module per command group.

Contract (product.md §2): ``--json`` prints one JSON object as the last line of stdout; exit 0 on
success, 1 when a check fails, 2 on bad input with one line naming the field and its allowed
range (no traceback). A damaged table file is bad input (2); a failed write (disk full, unwritable
file) or a run whose workers kept dying is one line and exit 1.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from .errors import BadInput

#: command-group modules; each defines ``register(subparsers)`` adding parsers whose
#: ``func(args) -> int`` runs the command.
GROUPS = ("cli_plant", "cli_table", "cli_campaign", "cli_results", "cli_plot", "cli_bench")


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 (argparse's own code too)."""

    def error(self, message):  # noqa: D401
        sys.stderr.write(f"sfrj: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sfrj", description="sfrj-mc: SFRJ thrust regulation engine")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in GROUPS:
        importlib.import_module(f"campaigns.{name}").register(sub)
    return parser


def emit_json(obj) -> None:
    """Print ``obj`` as one JSON line (the ``--json`` contract)."""
    print(json.dumps(obj, default=_default))


def _default(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        rc = _exit_code(exc)
        if rc is None:
            raise
        sys.stderr.write(f"sfrj: error: {' '.join(str(exc).split())}\n")
        return rc


def _exit_code(exc: BaseException) -> int | None:
    """2 for bad input (a damaged table file included); 1 for a failed write (disk full,
    unwritable file) or a run that lost its workers; None for a bug (the traceback shows)."""
    if isinstance(exc, BadInput):
        return 2
    # these modules are imported only by the commands that can raise their errors
    table = sys.modules.get("surrogate.table")
    if table is not None and isinstance(exc, table.TableError):
        return 2
    runner = sys.modules.get("campaigns.runner")
    if isinstance(exc, OSError) or (runner is not None and isinstance(exc, runner.RunError)):
        return 1
    return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
