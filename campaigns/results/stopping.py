"""Adaptive stopping (docs/studies.md §5): stop a campaign once its convergence rate is known
well enough, or is decided against a threshold.

A spec with a ``[stopping]`` table runs its chunks in case-id order; after each chunk written
the rule is checked at every chunk boundary of the contiguous prefix of written chunks not
checked yet (so the stop point is the first chunk boundary whose prefix of cases ``0..n-1``
satisfies the rule, whatever order the chunks arrived in, and a resumed run finds the same one).
The rule, at a prefix of ``n >= min_cases`` cases of which ``k`` converged, with ``[lo, hi]``
the 95 % Wilson interval of ``k / n`` (:func:`campaigns.results.analysis.wilson`):

``half_width``     ``(hi - lo) / 2 <= half_width``;
``max_fail_rate``  the 95 % Wilson interval of the failure rate ``(n - k) / n`` lies wholly
                   above ``max_fail_rate`` or wholly below it (strictly): decided;
``cap``            neither held before the last case (``cases``) was run.

``half_width`` is checked first where both are given. The stop record goes to the manifest as
``stopped``; chunks beyond the stop point (finished in the same wave of a parallel backend) are
removed, so a stopped campaign holds exactly the cases ``0..n-1`` and is complete.
"""

from __future__ import annotations

from .. import specs as specmod
from .analysis import wilson

REASONS = ("half_width", "max_fail_rate", "cap")


def rule_at(rule: dict, n: int, k: int, last: bool = False) -> dict | None:
    """The stop record at a prefix of ``n`` cases with ``k`` converged, or None (go on).

    Parameters
    ----------
    rule : dict
        A resolved ``[stopping]`` table.
    n, k : int
        Cases in the prefix, and how many of them converged.
    last : bool
        The prefix is the whole campaign (the cap): stop anyway, with reason ``cap``.

    Returns
    -------
    dict or None
        ``{reason, cases, converged, rate, ci95, half_width}`` (plus ``fail_ci95`` and
        ``decided`` = ``"above"`` | ``"below"`` when ``max_fail_rate`` is given).
    """
    if n <= 0:
        return None
    lo, hi = wilson(k, n)
    hw = (hi - lo) / 2
    out = {"reason": None, "cases": int(n), "converged": int(k), "rate": k / n,
           "ci95": [lo, hi], "half_width": hw}
    if "max_fail_rate" in rule:
        flo, fhi = wilson(n - k, n)
        m = rule["max_fail_rate"]
        out["fail_ci95"] = [flo, fhi]
        out["decided"] = "above" if flo > m else "below" if fhi < m else None
    if n >= rule["min_cases"]:
        if "half_width" in rule and hw <= rule["half_width"]:
            out["reason"] = "half_width"
        elif out.get("decided") is not None:
            out["reason"] = "max_fail_rate"
    if out["reason"] is None and last:
        out["reason"] = "cap"
    return out if out["reason"] is not None else None


class Stopper:
    """The rule's state over one run: per-chunk (cases, converged) counts and the prefix checked.

    Feed every chunk present (:meth:`add`), then :meth:`advance` after each one: it checks the
    boundaries of the contiguous prefix not checked yet, in order, and returns the stop record
    (with ``chunks``: the number of chunks in the stopped sample) once the rule holds.
    """

    def __init__(self, spec: dict, stopped: dict | None = None):
        self.spec = spec
        self.rule = spec["stopping"]
        self.n_chunks = specmod.n_chunks(spec)
        self.counts: dict[int, tuple[int, int]] = {}
        self.checked = 0          # chunk boundaries checked: the prefix 0..checked-1
        self.n = self.k = 0       # cases and converged in that prefix
        self.stopped = stopped

    def add(self, index: int, converged) -> None:
        """Record chunk ``index``'s ``converged`` column (booleans)."""
        import numpy as np

        c = np.asarray(converged, dtype=bool)
        self.counts[index] = (int(c.size), int(c.sum()))

    def wanted(self, index: int) -> bool:
        """Whether chunk ``index`` belongs to the sample (all of them until a stop)."""
        return self.stopped is None or index < int(self.stopped["chunks"])

    def advance(self) -> dict | None:
        """Check the new boundaries of the written prefix; the stop record, or None."""
        while self.stopped is None and self.checked in self.counts:
            n, k = self.counts[self.checked]
            self.n, self.k, self.checked = self.n + n, self.k + k, self.checked + 1
            rec = rule_at(self.rule, self.n, self.k, last=self.checked == self.n_chunks)
            if rec is not None:
                rec["chunks"] = self.checked
                self.stopped = rec
        return self.stopped


def complete(spec: dict, manifest: dict, done) -> bool:
    """Whether a campaign is complete: every chunk present; under ``[stopping]``, a stop
    recorded in the manifest and exactly the chunks of the stopped sample present."""
    if "stopping" not in spec:
        return len(done) == specmod.n_chunks(spec)
    st = manifest.get("stopped")
    return isinstance(st, dict) and sorted(done) == list(range(int(st["chunks"])))


def describe(st: dict) -> str:
    """The stop record in one line (``campaign status``, ``results summary``)."""
    why = {"half_width": "the 95 % interval's half-width reached its target",
           "max_fail_rate": f"the failure rate is decided ({st.get('decided')} max_fail_rate)",
           "cap": "the case cap was reached"}[st["reason"]]
    lo, hi = st["ci95"]
    return (f"stopped ({st['reason']}): {why}, at {st['cases']} cases: rate {st['rate']:.3f} "
            f"(95 % Wilson [{lo:.3f}, {hi:.3f}], half-width {st['half_width']:.4f})")
