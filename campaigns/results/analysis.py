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

Metrics beside convergence (:func:`case_metrics`, every campaign): per segment the overshoot and
the IAE (absolute and relative), per case the actuator travel, the steps at the actuator's rate
limit; all over the steps before burnout. :func:`summarize` gives their medians.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..core.errors import BadInput
from ..sampling.designs import replicate_interval
from .labelled import scalar_columns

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


def _valid_end(y: np.ndarray, burnout_step) -> int:
    """The number of steps before burnout (all of them without burnout): the engine's burnout
    step may be the first NaN step or the last finite one."""
    n = y.shape[0]
    if burnout_step is not None and 0 <= burnout_step < n:
        return int(burnout_step) + (1 if np.isfinite(y[burnout_step]) else 0)
    return n


def _settle(band: np.ndarray) -> int:
    """First index from which ``band`` holds to its end, -1 if its last value is out."""
    if band.size == 0 or not band[-1]:
        return -1
    out_idx = np.flatnonzero(~band)
    return int(out_idx[-1] + 1) if out_idx.size else 0


def _band_margin(err: np.ndarray, band: np.ndarray, scale: np.ndarray) -> float:
    """The worst ``(err - band) / scale`` of a window: <= 0 iff every ``err <= band`` exactly.

    The sign of ``err - band`` is exact in IEEE arithmetic (a difference of finite numbers is 0
    only when they are equal) and division by a positive scale keeps it; a positive quotient
    that underflows to 0 is lifted to the smallest positive number, so that the equivalence
    holds for every input. A zero command scales by 1 (its band is ``err <= 0``); NaN (a
    thrust lost at burnout) is +inf."""
    d = err - band
    q = d / np.where(scale > 0.0, scale, 1.0)
    q = np.where((d > 0.0) & (q <= 0.0), np.nextafter(0.0, 1.0), q)
    q = np.where(np.isnan(q), math.inf, q)
    return float(np.max(q)) if q.size else math.inf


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
    dict with ``status, converged, margin, segment_converged (list), settle_step,
    segment_settle_steps (list: steps from each segment's start until it stays in the band to the
    segment's end, -1 if it does not), final_abs_error_N, max_abs_error_late_N, n_steps_valid``.
    ``margin`` is the failure margin (docs/contracts.md §4, Convergence): the worst relative
    tracking error over every segment's convergence window less the band, ``max_k (|F_k - r_k|
    - tol |r_k|) / |r_k|`` (negative: converged with that much room), +inf for ``nonfinite``,
    ``unstart``, ``burnout`` and a segment that did not run; ``converged == (margin <= 0)``.
    """
    y = np.asarray(thrust, float)
    r = np.asarray(command, float)
    n = y.shape[0]
    burnt = burnout_step is not None and 0 <= burnout_step < n
    end = _valid_end(y, burnout_step)
    err = np.abs(y[:end] - r[:end])
    scale = np.abs(r[:end])
    lim = tol * scale                            # the band's half width per step [N]
    band = err <= lim                            # False where y is NaN
    finite = bool(np.all(np.isfinite(y[:end]))) and bool(np.all(np.isfinite(r[:end])))
    bounds = _segment_bounds(segment_steps)
    seg_ok, seg_settle, late, worst = [], [], [], []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        a, b = int(a), min(int(b), end)
        if b <= a:
            if stop_at_burnout:
                continue       # a segment entirely after burnout is not run
            seg_ok.append(False)
            seg_settle.append(-1)
            worst.append(math.inf)
            continue
        w = min(window, b - a)
        seg_ok.append(bool(np.all(band[b - w:b])))
        late.append(err[b - w:b])
        worst.append(_band_margin(err[b - w:b], lim[b - w:b], scale[b - w:b]))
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
    if status in ("nonfinite", "unstart", "burnout") or not seg_ok:
        margin = math.inf
    else:
        margin = max(worst)
    return {
        "status": status,
        "converged": status == "converged",
        "margin": margin,
        "segment_converged": seg_ok,
        "settle_step": settle,
        "segment_settle_steps": seg_settle,
        "final_abs_error_N": float(err[end - 1]) if end > 0 else math.nan,
        "max_abs_error_late_N": max_late,
        "n_steps_valid": int(end),
    }


#: the metric columns :func:`case_metrics` adds (docs/contracts.md §4, Metrics)
METRIC_COLUMNS = ("segment_overshoot", "segment_iae_N_s", "segment_iae_rel_s", "overshoot",
                  "iae_N_s", "iae_rel_s", "actuator_travel_mm", "rate_limited_steps")


def _finite_or_nan(x: float, *arrays) -> float:
    """``x``, or NaN where any of ``arrays`` holds a non-finite value."""
    return float(x) if all(np.all(np.isfinite(a)) for a in arrays) else math.nan


def case_metrics(thrust: np.ndarray, command: np.ndarray, segment_steps, *, dt: float,
                 burnout_step: int = -1, stop_at_burnout: bool = False, r_0=None,
                 rate_limited=None) -> dict:
    """Tracking and actuator metrics of one case, over its steps before burnout.

    Parameters
    ----------
    thrust, command : ndarray [n_steps]
        Thrust and command per step [N] (thrust NaN after burnout).
    segment_steps : list of int
        Steps per command segment (summing to n_steps).
    dt : float
        The sample time [s].
    burnout_step : int
        Step of burnout from the engine, -1 if none (read as :func:`analyze_case` does).
    stop_at_burnout : bool
        A segment entirely after burnout is left out of the per-segment lists (as
        ``segment_settle_steps``); otherwise it is NaN there.
    r_0 : ndarray [n_steps], optional
        The applied cowl radius [m] per step (``actuator_travel_mm`` is NaN without it).
    rate_limited : ndarray [n_steps] of bool, optional
        The actuator effect's rate-limit flag per step (0 steps without it).

    Returns
    -------
    dict
        ``segment_overshoot, segment_iae_N_s, segment_iae_rel_s`` (lists, one entry per segment
        as ``segment_settle_steps``) and ``overshoot, iae_N_s, iae_rel_s, actuator_travel_mm,
        rate_limited_steps``. With ``end`` the steps before burnout, segment j the steps
        ``[a_j, min(b_j, end))`` and ``e_k = y_k - r_k``:

        - overshoot_j = ``max(0, max_k s_j e_k / |r_k|)``, a fraction of the command, with
          ``s_j = sign(r_{a_j} - ref_j)`` the direction of the step into segment j:
          ``ref_j = r_{a_j - 1}`` (the previous segment's last command), and for the first
          segment ``ref_0 = y_0``, the open-loop thrust (step 0 runs at the nominal cowl, before
          the controller's first input). NaN for a zero step (``s_j = 0``: no direction).
          ``overshoot`` is the largest over the segments run.
        - IAE_j = ``sum_k |e_k| * dt`` [N s]; the relative IAE_j = ``sum_k |e_k| / |r_k| * dt``
          [s] (= IAE_j / command for a constant command). ``iae_N_s`` and ``iae_rel_s`` are the
          same sums over all steps before burnout.
        - ``actuator_travel_mm`` = ``1e3 * sum_k |r_0[k+1] - r_0[k]|`` over ``k + 1 < end``:
          the applied cowl radius' path length [mm] from the nominal cowl at step 0 (the
          mechanism's travel; it differs from the controller's ``|Δu|`` by the actuator's
          effectiveness, lag and rate limit).
        - ``rate_limited_steps``: steps ``k < end`` at which the actuator ran at its rate limit.

        A metric whose steps hold a non-finite thrust or command (or r_0) is NaN; a segment with
        no step before burnout is NaN; the case values are NaN when no step ran.
    """
    y = np.asarray(thrust, float)
    r = np.asarray(command, float)
    end = _valid_end(y, burnout_step)
    err = y[:end] - r[:end]
    seg_os, seg_iae, seg_rel = [], [], []
    bounds = _segment_bounds(segment_steps)
    for j, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        a, b = int(a), min(int(b), end)
        if b <= a:
            if not stop_at_burnout:
                seg_os.append(math.nan)
                seg_iae.append(math.nan)
                seg_rel.append(math.nan)
            continue
        e, rr = err[a:b], r[a:b]
        ref = y[0] if j == 0 else r[a - 1]
        s = float(np.sign(r[a] - ref)) if np.isfinite(r[a] - ref) else 0.0
        os_ = max(0.0, float(np.max(s * e / np.abs(rr)))) if s != 0.0 else math.nan
        seg_os.append(_finite_or_nan(os_, e))
        seg_iae.append(_finite_or_nan(np.sum(np.abs(e)) * dt, e))
        seg_rel.append(_finite_or_nan(np.sum(np.abs(e) / np.abs(rr)) * dt, e))
    run = [x for x in seg_os if not math.isnan(x)]
    ok = end > 0 and bool(np.all(np.isfinite(err)))
    overshoot = max(run) if run and ok else math.nan
    iae = _finite_or_nan(np.sum(np.abs(err)) * dt, err) if end > 0 else math.nan
    rel = (_finite_or_nan(np.sum(np.abs(err) / np.abs(r[:end])) * dt, err)
           if end > 0 else math.nan)
    travel = math.nan
    if r_0 is not None and end > 0:
        r0 = np.asarray(r_0, float)[:end]
        travel = _finite_or_nan(1e3 * np.sum(np.abs(np.diff(r0))), r0)
    limited = 0 if rate_limited is None else int(np.sum(np.asarray(rate_limited, bool)[:end]))
    return {"segment_overshoot": seg_os, "segment_iae_N_s": seg_iae,
            "segment_iae_rel_s": seg_rel, "overshoot": overshoot, "iae_N_s": iae,
            "iae_rel_s": rel, "actuator_travel_mm": travel, "rate_limited_steps": limited}


def analyze_chunk(cases: pd.DataFrame, thrust: np.ndarray, command: np.ndarray, *, tol: float,
                  window: int, stop_at_burnout: bool = False, dt: float = 0.05, r_0=None,
                  rate_limited=None) -> pd.DataFrame:
    """Add the convergence columns (and ``feasible``), then the metric columns
    (:data:`METRIC_COLUMNS`, :func:`case_metrics`), to an engine case table.

    ``cases`` needs ``segment_steps`` and ``commands_N``; ``burnout_step``, ``nonfinite``,
    ``thrust_min_N`` and ``thrust_max_N`` are used when present. ``dt`` is the sample time [s];
    ``r_0`` [n_cases, n_steps] the applied cowl radius [m] (``actuator_travel_mm`` is NaN
    without it) and ``rate_limited`` [n_cases, n_steps] the actuator's rate-limit flags (0 steps
    without it).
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
    mets = []
    for i, row in enumerate(cases.itertuples(index=False)):
        mets.append(case_metrics(
            thrust[i], command[i], list(row.segment_steps), dt=dt,
            burnout_step=int(getattr(row, "burnout_step", -1)), stop_at_burnout=stop_at_burnout,
            r_0=None if r_0 is None else r_0[i],
            rate_limited=None if rate_limited is None else rate_limited[i]))
    mets = pd.DataFrame(mets, columns=list(METRIC_COLUMNS))
    for col in METRIC_COLUMNS:
        if col.startswith("segment_"):
            out[col] = mets[col]
        else:
            out[col] = mets[col].to_numpy(np.int64 if col == "rate_limited_steps" else float)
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
    start (what a multi-command campaign wants).

    The metric medians (:data:`SUMMARY_METRICS`: ``overshoot_median, iae_N_s_median,
    iae_rel_s_median, actuator_travel_mm_median, rate_limited_steps_median,
    unstart_steps_median``) are over every case whose value is finite (NaN skipped, as pandas'
    ``median``): unlike the settle step these are defined for failing cases too; None where no
    case has one or the column is absent (results written before the metrics existed)."""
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
        **{f"{col}_median": _median(cases, col) for col in SUMMARY_METRICS},
    }


#: the case columns :func:`summarize` gives the median of (as ``<column>_median``)
SUMMARY_METRICS = ("overshoot", "iae_N_s", "iae_rel_s", "actuator_travel_mm",
                   "rate_limited_steps", "unstart_steps")


def _median(cases: pd.DataFrame, col: str) -> float | None:
    """The median of the finite values of case column ``col``, None if none or no column."""
    if col not in cases or not len(cases):
        return None
    x = cases[col].to_numpy(float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else None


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
        The name :class:`~campaigns.core.errors.BadInput` gives an unknown column.

    Returns
    -------
    list of dict
        One :func:`summarize` dict per group, plus ``group``: ``{column: value}``; groups in the
        sorted order of their values (pandas ``groupby``, missing values a group of their own).
    """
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
