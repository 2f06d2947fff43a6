"""Bad-input errors shared by the CLI, the specs and the API.

:class:`BadInput` is a ``ValueError`` that names the field and its allowed range; the CLI turns
it into exit code 2 and one line on stderr, without a traceback.
"""

from __future__ import annotations

import math


class BadInput(ValueError):
    """Invalid user input: ``field`` is the offending name, ``allowed`` the allowed range."""

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"invalid {field}={value!r}: allowed {allowed}")


def check_range(field: str, value, lo: float | None = None, hi: float | None = None,
                unit: str = "", lo_open: bool = False) -> float:
    """Return ``value`` as a finite float inside [lo, hi] (or (lo, hi] with ``lo_open``)."""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    allowed = f"{'(' if lo_open else '['}{lo_s}, {hi_s}]{(' ' + unit) if unit else ''}"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BadInput(field, value, f"a number in {allowed}") from None
    if isinstance(value, bool) or not math.isfinite(x):
        raise BadInput(field, value, f"a finite number in {allowed}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise BadInput(field, value, allowed)
    if hi is not None and x > hi:
        raise BadInput(field, value, allowed)
    return x
