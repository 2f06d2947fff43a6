"""Bad-input errors shared by the CLI, the specs and the API.

:class:`BadInput` is a ``ValueError`` that names the field and its allowed range; the CLI turns
it into exit code 2 and one line on stderr, without a traceback.
"""

from __future__ import annotations

import difflib
import math


class BadInput(ValueError):
    """Invalid user input: ``field`` is the offending name, ``allowed`` the allowed range."""

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"invalid {field}={value!r}: allowed {allowed}")


def did_you_mean(word, choices) -> str:
    """`` (did you mean 'x'?)``: the closest of ``choices`` to ``word``
    (:func:`difflib.get_close_matches`), or "" where none is close; what the one-line message of
    an unknown name (a key, a controller, a campaign, a command) ends with."""
    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, [str(c) for c in choices], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class UnknownKeys(BadInput):
    """The unknown keys of a spec, every one at once (docs/contracts.md §4): ``keys`` a list of
    (dotted key, value, the keys its table allows). One key reads as any BadInput (its field,
    what the table allows and the closest allowed key); several name them all in ``field``
    (``stepz, params.alpah``), each with its closest key (or, where none is close, what its
    table allows)."""

    def __init__(self, keys):
        self.keys = [(k, v, sorted(map(str, allowed))) for k, v, allowed in keys]
        if len(self.keys) == 1:
            k, v, allowed = self.keys[0]
            super().__init__(k, v, "one of the keys " + ", ".join(allowed)
                             + _suggest_key(k, allowed))
            return
        self.field = ", ".join(k for k, _, _ in self.keys)
        self.value = {k: v for k, v, _ in self.keys}
        self.allowed = "; ".join(
            f"{k}=" + repr(v) + (_suggest_key(k, allowed) or
                                 " (allowed there: " + ", ".join(allowed) + ")")
            for k, v, allowed in self.keys)
        ValueError.__init__(self, f"unknown keys {self.field}: {self.allowed}")


def _suggest_key(key: str, allowed) -> str:
    """`` (did you mean 'params.alpha'?)`` for the dotted ``key``: its last part matched
    against the keys its table allows, the suggestion dotted as the key is."""
    head, _, last = key.rpartition(".")
    close = difflib.get_close_matches(last, allowed, n=1)
    return f" (did you mean {(head + '.' if head else '') + close[0]!r}?)" if close else ""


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
