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


class Inert(BadInput):
    """An input that would take no effect in its context (campaigns.specs.spec.inert_inputs): a
    :class:`BadInput` (exit 2) that a caller composing specs (the adaptation study) may tell
    apart from an invalid one."""


def interval(lo: float | None, hi: float | None, lo_open: bool = False, unit: str = "") -> str:
    """The range as users read it: ``[lo, hi]``, ``(lo, hi]`` with ``lo_open``, None as -inf or
    inf, then the unit."""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{'(' if lo_open else '['}{lo_s}, {hi_s}]" + (f" {unit}" if unit else "")


def counted(n, noun: str, plural: str | None = None) -> str:
    """``n`` and its noun as users read it: "1 case", "0 cases", "3 cases" (``plural``: the
    noun's plural where it is not noun + "s")."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"


def in_range(x, lo: float | None, hi: float | None, lo_open: bool = False):
    """Whether ``x`` (a number or a NumPy array, elementwise) lies in :func:`interval`'s range."""
    ok = x == x  # True, or an all-True array of x's shape (NaN is never in range)
    if lo is not None:
        ok = ok & ((x > lo) if lo_open else (x >= lo))
    if hi is not None:
        ok = ok & (x <= hi)
    return ok


def check_range(field: str, value, lo: float | None = None, hi: float | None = None,
                unit: str = "", lo_open: bool = False) -> float:
    """Return ``value`` as a finite float inside [lo, hi] (or (lo, hi] with ``lo_open``)."""
    allowed = interval(lo, hi, lo_open, unit)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BadInput(field, value, f"a number in {allowed}") from None
    if isinstance(value, bool) or not math.isfinite(x):
        raise BadInput(field, value, f"a finite number in {allowed}")
    if not in_range(x, lo, hi, lo_open):
        raise BadInput(field, value, allowed)
    return x
