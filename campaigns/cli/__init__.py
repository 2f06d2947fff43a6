"""The ``sfrj`` command line: this dispatcher, one module per command group (``plant``,
``table``, ``campaign``, ``results``, ``plot``, ``report``, ``bench``, ``study``,
``reliability``, ``tune``), the output contract in ``_output``.

Contract (docs/contracts.md §2): ``--json`` prints one JSON object as the last line of stdout; exit 0 on
success, 1 when a check fails, 2 on bad input with one line naming the field and its allowed
range (no traceback). A damaged table file is bad input (2); a failed write (disk full, unwritable
file) or a run whose workers kept dying is one line and exit 1. An interrupt (Ctrl-C, SIGINT:
130; SIGTERM: 143) is one line saying what was done and how to go on (each command's
``interrupted(args)``); what was written stays (every file is written atomically).

Start-up is lazy: :func:`main` imports only the module of the command group named on the command
line (the others appear in ``sfrj --help`` as stubs with their one-line help, :data:`HELP`), and
each module imports JAX, pandas, pyarrow, DuckDB, Dask or matplotlib only inside the commands that
use them, so ``sfrj --help`` and ``sfrj campaign list`` import none of them.
"""

from __future__ import annotations

import argparse
import importlib
import re
import signal
import sys
import threading

from ._output import emit_json, exit_code

#: command-group modules of this package; each defines ``register(subparsers)`` adding parsers
#: whose ``func(args) -> int`` runs the command.
GROUPS = ("plant", "table", "campaign", "results", "plot", "report", "bench", "study",
          "reliability", "tune")
#: the top-level parsers each group module adds, with their one-line help: what ``sfrj --help``
#: lists without importing the modules (tests/test_cli_startup.py checks it against them)
HELP = {
    "plant": {"plant": "one quasi-static operating point",
              "envelope": "reachable thrust range over the cowl travel and burn"},
    "table": {"table": "build, check or describe the equilibrium table"},
    "campaign": {"campaign": "run Monte Carlo campaigns"},
    "results": {"results": "read a campaign's results"},
    "plot": {"plot": "the figures that fit a campaign"},
    "report": {"report": "one self-contained HTML report of a campaign"},
    "bench": {"bench": "benchmark the batched loop against the reference loop"},
    "study": {"study": "multi-campaign studies (the adaptation study)"},
    "reliability": {"reliability": "failure probability P(margin > 0) by subset simulation"},
    "tune": {"tune": "tune a controller over a campaign's draws (gradient, CMA-ES, TPE)"},
}


class Terminated(BaseException):
    """SIGTERM, raised in the main thread by :func:`main`'s handler: the way a KeyboardInterrupt
    goes (no ``except Exception`` catches it), so a terminated run ends as an interrupted one."""


def _raise_terminated(signum, frame):
    raise Terminated()


class _Version(argparse.Action):
    """``--version``: ``sfrj X.Y.Z``, the installed distribution's version (importlib.metadata:
    no heavy import), read only when asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="print the version and exit"):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib.metadata import PackageNotFoundError, version

        try:
            v = version("sfrj-mc")
        except PackageNotFoundError:  # a source tree run without installing it
            v = "unknown (not installed)"
        sys.stdout.write(f"sfrj {v}\n")
        parser.exit(0)


def interrupted_message(args) -> str:
    """The one line of an interrupted command: its ``interrupted(args)`` (what was done, how to
    go on), or a plain "interrupted" where it has none or it fails."""
    hint = getattr(args, "interrupted", None)
    try:
        text = hint(args) if callable(hint) else None
    except Exception:  # the message must not fail the exit: fall back to the plain one
        text = None
    return " ".join((text or "interrupted").split())


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 (argparse's own code too)."""

    def error(self, message):  # noqa: D401
        # "argument --jobs: 0 is outside ..." -> "--jobs: 0 is outside ...": the flag first
        message = message.removeprefix("argument ")
        # an unknown choice (a command, --controller, --backend): the closest one
        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:
            from ..core.errors import did_you_mean

            message += did_you_mean(m.group(1), re.findall(r"'([^']*)'", m.group(2)))
        sys.stderr.write(f"sfrj: error: {' '.join(message.split())}\n")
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
    parser.add_argument("--version", action=_Version)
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
    # SIGTERM as an interrupt (Python's default dies without cleanup): only in the main thread,
    # the previous handler restored afterwards (main may run inside another program)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if main_thread else None
    try:
        return int(args.func(args) or 0)
    except (KeyboardInterrupt, Terminated) as exc:
        sys.stdout.flush()
        sys.stderr.write(f"sfrj: {interrupted_message(args)}\n")
        return 143 if isinstance(exc, Terminated) else 130
    except Exception as exc:
        rc = exit_code(exc)
        if rc is None:
            raise
        sys.stderr.write(f"sfrj: error: {' '.join(str(exc).split())}\n")
        return rc
    finally:
        if main_thread:  # None: a handler not set from Python (the default, then)
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


__all__ = ["Terminated", "build_parser", "emit_json", "interrupted_message", "main"]
