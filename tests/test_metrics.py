"""The case metrics beside convergence (docs/contracts.md §4, Metrics; campaigns.results.analysis
``case_metrics``): per-segment overshoot and IAE (absolute, relative), actuator travel, steps at
the rate limit, and their medians in the summary.

Slow twins: each metric of two tiny real campaigns (``mc-alpha-eta`` with three commands, one
step up from the open-loop thrust, one up, one down; and ``actuator-lag`` with a 0.5 mm/s rate
limit, so that the actuator runs at its limit) is recomputed directly with NumPy from the stored
histories (``thrust_N, command_N, r_0_m, rate_limited``). Tolerances:

- the overshoot and the rate-limited count are exact (the same max, differences and divisions
  of the same stored doubles; a count of booleans);
- the IAEs and the travel are sums: the twin sums each segment with ``math.fsum`` (correctly
  rounded), the analysis with NumPy's pairwise ``np.sum``; the two differ by float round-off,
  at most ~n eps of the sum for n <= 120 terms, so rtol 1e-12;
- the summary medians equal pandas' ``median`` (NaN skipped) exactly: the same middle values.

Hand-made arrays pin the edge cases: burnout mid-segment, a segment after burnout (with and
without ``stop_at_burnout``), NaN before burnout, a step down against a step up, a zero step,
and the first segment's direction from the open-loop thrust.
"""

import io
import math

import numpy as np
import pandas as pd
import pytest

from campaigns.api import run
from campaigns.cli.results import print_summary
from campaigns.results.analysis import (
    METRIC_COLUMNS,
    SUMMARY_METRICS,
    analyze_case,
    analyze_chunk,
    case_metrics,
    summarize,
    summarize_by,
)

#: sums of <= 120 doubles in another order (fsum vs pairwise): float round-off
SUM_RTOL = 1e-12
DT = 0.05


@pytest.fixture(scope="module")
def steps3(tmp_path_factory):
    """mc-alpha-eta, 4 cases x 120 steps, commands 100 / 110 / 95 N (40 steps each)."""
    out = tmp_path_factory.mktemp("metrics") / "steps3"
    return run("mc-alpha-eta", out=out, progress=False, cases=4, steps=120, histories="all",
               commands={"rule": "fixed", "values_N": [100.0, 110.0, 95.0],
                         "segment_steps": [40, 40, 40]}, convergence={"window": 20})


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    """actuator-lag, 4 cases x 100 steps, the cowl's rate limited to 0.5 mm/s."""
    out = tmp_path_factory.mktemp("metrics") / "limited"
    return run("actuator-lag", out=out, progress=False, cases=4, steps=100, histories="all",
               **{"params.rate_mm_s": 0.5})


def _twin(h: pd.DataFrame, segs, n_valid: int) -> dict:
    """The metrics of one case from its stored history, written out directly."""
    y = h["thrust_N"].to_numpy()[:n_valid]
    r = h["command_N"].to_numpy()[:n_valid]
    starts = np.r_[0, np.cumsum(segs)[:-1]]
    ends = np.minimum(np.cumsum(segs), n_valid)
    os_, iae, rel = [], [], []
    for j, (a, b) in enumerate(zip(starts, ends, strict=True)):
        before = y[0] if j == 0 else r[a - 1]      # the open-loop thrust, or the last command
        up = r[a] > before
        beyond = (y[a:b] - r[a:b]) if up else (r[a:b] - y[a:b])
        os_.append(max(0.0, float(np.max(beyond / r[a:b]))))
        iae.append(math.fsum(abs(y[k] - r[k]) * DT for k in range(a, b)))
        rel.append(math.fsum(abs(y[k] - r[k]) / r[k] * DT for k in range(a, b)))
    r0 = h["r_0_m"].to_numpy()[:n_valid] * 1e3
    out = {"segment_overshoot": os_, "segment_iae_N_s": iae, "segment_iae_rel_s": rel,
           "overshoot": max(os_),
           "iae_N_s": math.fsum(abs(a - b) * DT for a, b in zip(y, r, strict=True)),
           "iae_rel_s": math.fsum(abs(a - b) / b * DT for a, b in zip(y, r, strict=True)),
           "actuator_travel_mm": math.fsum(abs(r0[k + 1] - r0[k]) for k in range(n_valid - 1))}
    out["rate_limited_steps"] = (int(h["rate_limited"].to_numpy()[:n_valid].sum())
                                 if "rate_limited" in h else 0)
    return out


def _check_against_histories(c) -> pd.DataFrame:
    cases = c.cases
    hist = c.histories()
    for col in METRIC_COLUMNS:
        assert col in cases, col
    for row in cases.itertuples(index=False):
        h = hist[hist["case_id"] == row.case_id].sort_values("k")
        want = _twin(h, list(row.segment_steps), int(row.n_steps_valid))
        got = row._asdict()
        assert got["segment_overshoot"].tolist() == want["segment_overshoot"]   # exact
        assert got["overshoot"] == want["overshoot"]
        assert got["rate_limited_steps"] == want["rate_limited_steps"]
        for key in ("segment_iae_N_s", "segment_iae_rel_s"):
            np.testing.assert_allclose(got[key], want[key], rtol=SUM_RTOL, atol=0)
        for key in ("iae_N_s", "iae_rel_s", "actuator_travel_mm"):
            assert got[key] == pytest.approx(want[key], rel=SUM_RTOL, abs=0), key
    return cases


def test_metrics_equal_the_histories(steps3):
    cases = _check_against_histories(steps3)
    assert cases["rate_limited_steps"].tolist() == [0] * 4       # no actuator effect
    assert cases["rate_limited_steps"].dtype == np.int64
    assert (cases["actuator_travel_mm"] > 0).all() and (cases["iae_N_s"] > 0).all()
    # relative IAE of a constant command is the IAE over the command (to round-off)
    for row in cases.itertuples():
        np.testing.assert_allclose(np.asarray(row.segment_iae_rel_s) * row.commands_N,
                                   row.segment_iae_N_s, rtol=SUM_RTOL)


def test_rate_limited_steps_from_the_actuator(limited):
    cases = _check_against_histories(limited)
    assert (cases["rate_limited_steps"] > 0).all()
    # the actuator moves at most 0.5 mm/s * dt per step, the cowl k_e times that: the travel
    # is at most that times the steps (1e-12: the round-off of r_0 in metres)
    bound = 0.5 * DT * cases["k_e"] * (cases["n_steps_valid"] - 1)
    assert (cases["actuator_travel_mm"] <= bound * (1 + 1e-12)).all()


def test_summary_medians_equal_pandas(steps3, limited):
    for c in (steps3, limited):
        cases = c.cases
        s = summarize(cases, c.spec["name"])
        for col in SUMMARY_METRICS:
            assert s[f"{col}_median"] == float(cases[col].median()), col
        # the existing keys are untouched by the metrics
        base = summarize(cases.drop(columns=list(METRIC_COLUMNS)), c.spec["name"])
        for k, v in base.items():
            if k[:-7] not in SUMMARY_METRICS:
                assert s[k] == v, k
        text = io.StringIO()
        print_summary(s, text)
        line = text.getvalue().splitlines()[3]
        assert line.startswith("  medians: overshoot ") and "actuator travel" in line
        assert f"IAE {s['iae_N_s_median']:.2f} N s" in line
    # the grouped summary carries them per group
    both = pd.concat([steps3.cases, limited.cases], ignore_index=True)
    both["campaign"] = ["a"] * 4 + ["b"] * 4
    for g, (_, sub) in zip(summarize_by(both, "x", ["campaign"]), both.groupby("campaign"),
                           strict=True):
        for col in SUMMARY_METRICS:
            assert g[f"{col}_median"] == float(sub[col].median()), col


# --- hand-made arrays -------------------------------------------------------------------------
def _profile(cmds, segs):
    return np.concatenate([np.full(s, c, float) for c, s in zip(cmds, segs, strict=True)])


def test_overshoot_direction_up_and_down():
    r = _profile([100.0, 90.0], [20, 20])
    y = r.copy()
    y[0] = 80.0                  # open-loop thrust below: the first step is up
    y[5] = 103.0                 # 3 % beyond, upwards
    y[25] = 88.0                 # step down: 2 N below 90 is beyond
    y[30] = 95.0                 # above 90 after the step down: not an overshoot
    m = case_metrics(y, r, [20, 20], dt=DT)
    assert m["segment_overshoot"] == [pytest.approx(0.03, rel=1e-15),
                                      pytest.approx(2.0 / 90.0, rel=1e-15)]
    assert m["overshoot"] == m["segment_overshoot"][0]
    # the first segment from above: the open-loop thrust at 120 N, a command of 100 N
    y2 = np.full(20, 100.0)
    y2[0], y2[3], y2[9] = 120.0, 103.0, 97.0
    m = case_metrics(y2, np.full(20, 100.0), [20], dt=DT)
    assert m["segment_overshoot"] == [pytest.approx(0.03, rel=1e-15)]
    # never crossing: 0
    m = case_metrics(np.linspace(80.0, 99.0, 20), np.full(20, 100.0), [20], dt=DT)
    assert m["segment_overshoot"] == [0.0]


def test_zero_step_has_no_overshoot():
    r = np.full(40, 100.0)
    y = r.copy()
    y[0] = 90.0
    y[30] = 105.0
    m = case_metrics(y, r, [20, 20], dt=DT)
    assert m["segment_overshoot"][0] == 0.0 and math.isnan(m["segment_overshoot"][1])
    assert m["overshoot"] == 0.0     # the largest over the segments that have a direction


def test_iae_and_travel_by_hand():
    r = _profile([100.0, 110.0], [4, 4])
    y = np.array([90.0, 95.0, 100.0, 101.0, 100.0, 105.0, 110.0, 110.0])
    r0 = np.array([30.0, 29.0, 29.5, 29.5, 28.0, 28.0, 27.0, 27.5]) * 1e-3
    lim = np.array([0, 1, 1, 0, 0, 1, 0, 0], bool)
    m = case_metrics(y, r, [4, 4], dt=0.1, r_0=r0, rate_limited=lim)
    assert m["segment_iae_N_s"] == pytest.approx([1.6, 1.5], rel=1e-14)
    assert m["segment_iae_rel_s"] == pytest.approx([0.016, 1.5 / 110], rel=1e-14)
    assert m["iae_N_s"] == pytest.approx(3.1, rel=1e-14)
    assert m["actuator_travel_mm"] == pytest.approx(1 + 0.5 + 1.5 + 1 + 0.5, rel=1e-12)
    assert m["rate_limited_steps"] == 3
    m = case_metrics(y, r, [4, 4], dt=0.1)     # no cowl history, no actuator effect
    assert math.isnan(m["actuator_travel_mm"]) and m["rate_limited_steps"] == 0


def test_burnout_mid_segment_and_after():
    r = _profile([100.0, 110.0], [20, 20])
    y = r.copy()
    y[0] = 90.0
    y[25:] = np.nan                             # burnt out at 25
    r0 = np.full(40, 0.03)
    r0[30] = 0.02                                # after burnout: not counted
    lim = np.zeros(40, bool)
    lim[[3, 27]] = True
    m = case_metrics(y, r, [20, 20], dt=DT, burnout_step=25, r_0=r0, rate_limited=lim)
    assert m["segment_iae_N_s"] == [pytest.approx(10 * DT), 0.0]  # over [20, 25) only
    assert m["segment_overshoot"] == [0.0, 0.0]
    assert m["iae_N_s"] == pytest.approx(10 * DT) and m["actuator_travel_mm"] == 0.0
    assert m["rate_limited_steps"] == 1
    # the burnout step reported as the last finite step reads the same
    assert case_metrics(y, r, [20, 20], dt=DT, burnout_step=24) == case_metrics(
        y, r, [20, 20], dt=DT, burnout_step=25)
    # a segment entirely after burnout: NaN, or left out with stop_at_burnout
    y[15:] = np.nan
    m = case_metrics(y, r, [20, 20], dt=DT, burnout_step=15)
    assert len(m["segment_iae_N_s"]) == 2 and math.isnan(m["segment_iae_N_s"][1])
    assert math.isnan(m["segment_overshoot"][1]) and m["iae_N_s"] == pytest.approx(10 * DT)
    m = case_metrics(y, r, [20, 20], dt=DT, burnout_step=15, stop_at_burnout=True)
    assert len(m["segment_iae_N_s"]) == 1
    assert len(m["segment_overshoot"]) == len(analyze_case(
        y, r, [20, 20], tol=0.01, window=5, burnout_step=15,
        stop_at_burnout=True)["segment_settle_steps"])


def test_nonfinite_before_burnout_is_nan():
    r = np.full(30, 100.0)
    y = r.copy()
    y[0] = 90.0
    y[12] = np.inf
    r0 = np.full(30, 0.03)
    r0[5] = np.nan
    m = case_metrics(y, r, [10, 20], dt=DT, r_0=r0)
    assert m["segment_iae_N_s"][0] == pytest.approx(10 * DT)   # the finite segment
    for key in ("overshoot", "iae_N_s", "iae_rel_s", "actuator_travel_mm"):
        assert math.isnan(m[key]), key
    assert math.isnan(m["segment_iae_N_s"][1]) and math.isnan(m["segment_overshoot"][1])


def test_chunk_columns_and_summary_without_metrics():
    segs = [10, 10]
    cases = pd.DataFrame({"case_id": [0, 1], "commands_N": [[100.0, 110.0]] * 2,
                          "segment_steps": [segs] * 2, "burnout_step": [-1, 15],
                          "unstart_steps": [0, 2]})
    r = np.stack([_profile(c, segs) for c in cases["commands_N"]])
    y = r.copy()
    y[:, 0] = 95.0
    y[1, 15:] = np.nan
    out = analyze_chunk(cases, y, r, tol=0.01, window=3, dt=DT, r_0=np.full((2, 20), 0.03),
                        rate_limited=np.ones((2, 20), bool))
    assert list(out.columns[-len(METRIC_COLUMNS):]) == list(METRIC_COLUMNS)
    assert out["rate_limited_steps"].tolist() == [20, 15]
    assert out["segment_overshoot"].tolist() == [[0.0, 0.0], [0.0, 0.0]]
    s = summarize(out, "t")
    assert s["rate_limited_steps_median"] == 17.5 and s["unstart_steps_median"] == 1.0
    # a case table written before the metrics (or an empty one): None
    old = summarize(out.drop(columns=list(METRIC_COLUMNS) + ["unstart_steps"]), "t")
    assert all(old[f"{c}_median"] is None for c in SUMMARY_METRICS)
    assert all(summarize(out.iloc[:0], "t")[f"{c}_median"] is None for c in SUMMARY_METRICS)
    # NaN values are skipped (pandas' median)
    out.loc[0, "iae_N_s"] = np.nan
    assert summarize(out, "t")["iae_N_s_median"] == out["iae_N_s"].median()
