"""Convergence of each case, and rates with Wilson intervals (docs/contracts.md §4).

Convergence (ours; the paper does not define it): a case converged iff its thrust is finite
throughout and, for every command segment, ``|thrust - command| <= tol * command`` over the last
``window`` steps of the segment. Status per case, first match wins:

``nonfinite``      a non-finite thrust before burnout (or the engine's ``nonfinite`` flag);
``unstart``        the inlet's critical-recovery margin went below 0 at some step before
                   burnout (the engine's ``unstart_steps``): the inlet left its operable region;
``burnout``        the grain burned out inside the run (unless the spec says ``stop_at_burnout``,
                   where burnout ends the last segment and is expected: the full-burn campaign);
``converged``      every segment in the band over its last ``window`` steps;
``not_converged``  otherwise.

``feasible``: every command of the case lies in its reachable range
``[thrust_min_N, thrust_max_N]``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

#: two-sided 95 % normal quantile, Phi^-1(0.975)
Z95 = 1.959963984540054

STATUSES = ("converged", "not_converged", "nonfinite", "unstart", "burnout")


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (two-sided, default 95 %).

    ``(p + z^2/2n -/+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``p = k/n``; ``(nan, nan)``
    when ``n == 0``.
    """
    if n <= 0:
        return (math.nan, math.nan)
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _segment_bounds(segment_steps) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(np.asarray(segment_steps, dtype=np.int64))])


def _settle(band: np.ndarray) -> int:
    """First index from which ``band`` holds to its end, -1 if its last value is out."""
    if band.size == 0 or not band[-1]:
        return -1
    out_idx = np.flatnonzero(~band)
    return int(out_idx[-1] + 1) if out_idx.size else 0


def analyze_case(thrust: np.ndarray, command: np.ndarray, segment_steps, *, tol: float,
                 window: int, burnout_step: int = -1, nonfinite: bool = False,
                 stop_at_burnout: bool = False, unstart_steps: int = 0) -> dict:
    """Convergence metrics of one case.

    Parameters
    ----------
    thrust, command : ndarray [n_steps]
        Thrust and command per step [N] (thrust NaN after burnout).
    segment_steps : list of int
        Steps per command segment (summing to n_steps).
    tol, window : float, int
        Relative band and the number of last steps of each segment that must lie in it.
    burnout_step : int
        Step of burnout from the engine, -1 if none.
    nonfinite : bool
        The engine's non-finite flag.
    stop_at_burnout : bool
        Burnout ends the last segment instead of failing the case.
    unstart_steps : int
        Steps with a negative inlet margin (any: status ``unstart``).

    Returns
    -------
    dict with ``status, converged, segment_converged (list), settle_step,
    segment_settle_steps (list: steps from each segment's start until it stays in the band to the
    segment's end, -1 if it does not), final_abs_error_N, max_abs_error_late_N, n_steps_valid``.
    """
    y = np.asarray(thrust, float)
    r = np.asarray(command, float)
    n = y.shape[0]
    end = n
    burnt = burnout_step is not None and 0 <= burnout_step < n
    if burnt:
        # the engine's burnout step may be the first NaN step or the last finite one
        end = int(burnout_step) + (1 if np.isfinite(y[burnout_step]) else 0)
    err = np.abs(y[:end] - r[:end])
    band = err <= tol * np.abs(r[:end])          # False where y is NaN
    finite = bool(np.all(np.isfinite(y[:end]))) and bool(np.all(np.isfinite(r[:end])))
    bounds = _segment_bounds(segment_steps)
    seg_ok, seg_settle, late = [], [], []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        a, b = int(a), min(int(b), end)
        if b <= a:
            if stop_at_burnout:
                continue       # a segment entirely after burnout is not run
            seg_ok.append(False)
            seg_settle.append(-1)
            continue
        w = min(window, b - a)
        seg_ok.append(bool(np.all(band[b - w:b])))
        late.append(err[b - w:b])
        seg_settle.append(_settle(band[a:b]))
    settle = _settle(band)
    late_all = np.concatenate(late) if late else np.array([])
    if late_all.size and np.all(np.isfinite(late_all)):
        max_late = float(np.max(late_all))
    else:
        max_late = math.nan
    if nonfinite or not finite:
        status = "nonfinite"
    elif unstart_steps > 0:
        status = "unstart"
    elif burnt and not stop_at_burnout:
        status = "burnout"
    elif seg_ok and all(seg_ok):
        status = "converged"
    else:
        status = "not_converged"
    return {
        "status": status,
        "converged": status == "converged",
        "segment_converged": seg_ok,
        "settle_step": settle,
        "segment_settle_steps": seg_settle,
        "final_abs_error_N": float(err[end - 1]) if end > 0 else math.nan,
        "max_abs_error_late_N": max_late,
        "n_steps_valid": int(end),
    }


def analyze_chunk(cases: pd.DataFrame, thrust: np.ndarray, command: np.ndarray, *, tol: float,
                  window: int, stop_at_burnout: bool = False) -> pd.DataFrame:
    """Add the convergence columns (and ``feasible``) to an engine case table.

    ``cases`` needs ``segment_steps`` and ``commands_N``; ``burnout_step``, ``nonfinite``,
    ``thrust_min_N`` and ``thrust_max_N`` are used when present.
    """
    rows = []
    for i, row in enumerate(cases.itertuples(index=False)):
        rows.append(analyze_case(
            thrust[i], command[i], list(row.segment_steps), tol=tol, window=window,
            burnout_step=int(getattr(row, "burnout_step", -1)),
            nonfinite=bool(getattr(row, "nonfinite", False)), stop_at_burnout=stop_at_burnout,
            unstart_steps=int(getattr(row, "unstart_steps", 0))))
    out = cases.reset_index(drop=True).copy()
    metrics = pd.DataFrame(rows)
    for col in metrics.columns:
        out[col] = metrics[col].to_numpy() if not col.startswith("segment_") else metrics[col]
    out["converged"] = out["converged"].astype(bool)
    out["settle_step"] = out["settle_step"].astype(np.int64)
    out["n_steps_valid"] = out["n_steps_valid"].astype(np.int64)
    if "feasible" in cases:  # decided by the engine (a trajectory: checked along the run)
        out["feasible"] = cases["feasible"].to_numpy(bool)
    elif "thrust_min_N" in out and "thrust_max_N" in out:
        out["feasible"] = [
            bool(np.all((np.asarray(c) >= lo) & (np.asarray(c) <= hi)))
            for c, lo, hi in zip(out["commands_N"], out["thrust_min_N"], out["thrust_max_N"],
                                 strict=True)]
    else:
        out["feasible"] = True
    return out


def _replicate_cis(cases: pd.DataFrame, conv: np.ndarray, feas: np.ndarray):
    """The intervals of a sobol / lhs case table (its ``qmc_replicate`` column, docs/studies.md
    §2): ``(interval, ci95, interval_feasible, ci95_feasible)``, or None without the column.

    Each replicate is an independent scrambling, so its rate is one independent estimate and the
    interval is Student's t over the R replicate rates (replicates with no case of the kind left
    out). Where fewer than 2 replicates are present, or every replicate has the same rate (no
    spread to read, e.g. all converged), it is Wilson's of the pooled count, and says so."""
    if "qmc_replicate" not in cases or not len(cases):
        return None
    from .designs import replicate_interval

    rep = cases["qmc_replicate"].to_numpy(np.int64)
    groups = [rep == r for r in np.unique(rep)]
    out = []
    for ok, within in ((conv, np.ones_like(conv)), (conv & feas, feas)):
        rates = [float(ok[g].sum() / (within & g).sum()) for g in groups if (within & g).any()]
        if len(rates) >= 2 and min(rates) < max(rates):
            out += [f"qmc-replicates (R={len(rates)}, Student t)",
                    replicate_interval(rates)[1:]]
        else:
            why = ("fewer than 2 qmc replicates" if len(rates) < 2
                   else f"the {len(rates)} qmc replicates agree")
            out += [f"wilson ({why})", wilson(int(ok.sum()), int(within.sum()))]
    return tuple(out)


def summarize(cases: pd.DataFrame, campaign: str) -> dict:
    """The ``results summary`` dict: ``campaign, cases, converged, rate, ci95, interval,
    feasible_cases, rate_feasible, ci95_feasible, settle_step_median,
    segment_settle_step_median, statuses``.

    ``interval`` (``interval_feasible``) names the 95 % interval of ``ci95`` (``ci95_feasible``):
    ``"wilson"`` (the Wilson score interval of independent draws), or under ``sampling = "sobol"
    | "lhs"`` ``"qmc-replicates (R=..., Student t)"`` (:func:`_replicate_cis`).
    ``settle_step_median`` is over converged cases (step from which a case stays in the band to
    the end); ``segment_settle_step_median`` over their segments, counted from each segment's
    start (what a multi-command campaign wants)."""
    n = int(len(cases))
    conv = cases["converged"].to_numpy(bool) if n else np.zeros(0, bool)
    feas = cases["feasible"].to_numpy(bool) if n else np.zeros(0, bool)
    k = int(conv.sum())
    nf = int(feas.sum())
    kf = int((conv & feas).sum())

    def _nan_none(x):
        return None if x is None or (isinstance(x, float) and math.isnan(x)) else x

    settle = cases.loc[conv, "settle_step"].to_numpy() if n else np.zeros(0)
    statuses = {s: int((cases["status"] == s).sum()) if n else 0 for s in STATUSES}
    seg = []
    if n and "segment_settle_steps" in cases:
        for v in cases.loc[conv, "segment_settle_steps"]:
            seg.extend(int(x) for x in v)
    interval, ci, interval_f, ci_f = (_replicate_cis(cases, conv, feas)
                                      or ("wilson", wilson(k, n), "wilson", wilson(kf, nf)))
    return {
        "campaign": campaign,
        "cases": n,
        "converged": k,
        "rate": _nan_none(k / n if n else None),
        "ci95": [_nan_none(x) for x in ci],
        "interval": interval,
        "feasible_cases": nf,
        "converged_feasible": kf,
        "rate_feasible": _nan_none(kf / nf if nf else None),
        "ci95_feasible": [_nan_none(x) for x in ci_f],
        "interval_feasible": interval_f,
        "settle_step_median": float(np.median(settle)) if settle.size else None,
        "segment_settle_step_median": float(np.median(seg)) if seg else None,
        "statuses": statuses,
    }


def _plain(x):
    """A group value as plain Python (JSON): NumPy scalars unwrapped, NaN as None."""
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and math.isnan(x):
        return None
    return x


def summarize_by(cases: pd.DataFrame, campaign: str, by, field: str = "--by") -> list[dict]:
    """:func:`summarize` applied to each group of cases sharing the values of the columns ``by``.

    Parameters
    ----------
    cases : DataFrame
        The case table.
    campaign : str
        The campaign name (each group's ``campaign``).
    by : list of str
        Scalar case columns (a list-valued column such as ``commands_N`` cannot group).
    field : str
        The name :class:`~campaigns.errors.BadInput` gives an unknown column.

    Returns
    -------
    list of dict
        One :func:`summarize` dict per group, plus ``group``: ``{column: value}``; groups in the
        sorted order of their values (pandas ``groupby``, missing values a group of their own).
    """
    from .errors import BadInput
    from .labelled import scalar_columns

    by = [by] if isinstance(by, str) else list(by)
    allowed = scalar_columns(cases)
    if not by:
        raise BadInput(field, "", "comma-separated scalar case columns: " + ", ".join(allowed))
    for col in by:
        if col not in allowed:
            raise BadInput(field, col, "comma-separated scalar case columns: " + ", ".join(allowed))
    out = []
    for key, sub in cases.groupby(by, sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        group = {col: _plain(v) for col, v in zip(by, key, strict=True)}
        out.append({"group": group, **summarize(sub, campaign)})
    return out
