"""The ``sfrj`` command line: this dispatcher, one module per command group (``plant``,
``table``, ``campaign``, ``results``, ``plot``, ``bench``, ``study``, ``reliability``, ``tune``), the output contract in ``_output``.

Contract (docs/contracts.md §2): ``--json`` prints one JSON object as the last line of stdout; exit 0 on
success, 1 when a check fails, 2 on bad input with one line naming the field and its allowed
range (no traceback). A damaged table file is bad input (2); a failed write (disk full, unwritable
file) or a run whose workers kept dying is one line and exit 1.

Start-up is lazy: :func:`main` imports only the module of the command group named on the command
line (the others appear in ``sfrj --help`` as stubs with their one-line help, :data:`HELP`), and
each module imports JAX, pandas, pyarrow, DuckDB, Dask or matplotlib only inside the commands that
use them, so ``sfrj --help`` and ``sfrj campaign list`` import none of them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ._output import emit_json, exit_code

#: command-group modules of this package; each defines ``register(subparsers)`` adding parsers
#: whose ``func(args) -> int`` runs the command.
GROUPS = ("plant", "table", "campaign", "results", "plot", "bench", "study", "reliability",
          "tune")
#: the top-level parsers each group module adds, with their one-line help: what ``sfrj --help``
#: lists without importing the modules (tests/test_cli_startup.py checks it against them)
HELP = {
    "plant": {"plant": "one quasi-static operating point",
              "envelope": "reachable thrust range over the cowl travel and burn"},
    "table": {"table": "build, check or describe the equilibrium table"},
    "campaign": {"campaign": "run Monte Carlo campaigns"},
    "results": {"results": "read a campaign's results"},
    "plot": {"plot": "the figures that fit a campaign"},
    "bench": {"bench": "benchmark the batched loop against the reference loop"},
    "study": {"study": "multi-campaign studies (the adaptation study)"},
    "reliability": {"reliability": "failure probability P(margin > 0) by subset simulation"},
    "tune": {"tune": "tune a controller over a campaign's draws (gradient, CMA-ES, TPE)"},
}


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 (argparse's own code too)."""

    def error(self, message):  # noqa: D401
        sys.stderr.write(f"sfrj: error: {message}\n")
        raise SystemExit(2)


def _group_of(argv) -> str | None:
    """The group whose module the command line needs: that of its first word, if a command."""
    for word in argv:
        if not word.startswith("-"):
            return next((g for g, cmds in HELP.items() if word in cmds), None)
    return None


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The ``sfrj`` parser. With ``argv``, only the group ``argv`` names is imported and
    registered in full (the others are stubs: their name and help); without, every group."""
    parser = _Parser(prog="sfrj", description="sfrj-mc: SFRJ thrust regulation engine")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    wanted = GROUPS if argv is None else (_group_of(argv),)
    for name in GROUPS:
        if name in wanted:
            importlib.import_module(f"campaigns.cli.{name}").register(sub)
        else:
            for cmd, text in HELP[name].items():
                sub.add_parser(cmd, help=text)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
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
