"""The CLI's output contract: one JSON line for ``--json``, and exit codes (contracts §2).

Its own module, so that the command modules and the dispatcher (``campaigns.cli``) import it
and not each other.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from ..core.atomic import json_default
from ..core.errors import BadInput, in_range, interval


def emit_json(obj) -> None:
    """Print ``obj`` as one JSON line (the ``--json`` contract)."""
    print(json.dumps(obj, default=_default))


def _default(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return json_default(x)  # a resolved spec or one of its tables; else TypeError


def number_in(lo: float | None, hi: float | None, integer: bool = False):
    """An argparse ``type``: the number (an int with ``integer``) in [lo, hi], else an
    ``ArgumentTypeError`` saying the value and the allowed range, which argparse prefixes with
    the flag: ``--min-rate: 2 is outside the allowed range [0, 1]`` (exit 2)."""
    kind = "an integer" if integer else "a number"
    rng = interval(lo, hi)

    def convert(text: str):
        try:
            x = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind} in {rng}") from None
        if not (integer or math.isfinite(x)) or not in_range(x, lo, hi):
            raise argparse.ArgumentTypeError(f"{text} is outside the allowed range {rng}")
        return x

    convert.__name__ = kind.split()[-1]  # argparse names it in no message we let through
    return convert


def exit_code(exc: BaseException) -> int | None:
    """2 for bad input (a damaged table file included); 1 for a failed write (disk full,
    unwritable file) or a run that lost its workers; None for a bug (the traceback shows)."""
    if isinstance(exc, BadInput):
        return 2
    # these modules are imported only by the commands that can raise their errors
    table = sys.modules.get("surrogate.table")
    if table is not None and isinstance(exc, table.TableError):
        return 2
    runner = sys.modules.get("campaigns.execution.runner")
    if isinstance(exc, OSError) or (runner is not None and isinstance(exc, runner.RunError)):
        return 1
    return None
