"""Convergence analysis on synthetic arrays, and the Wilson interval in closed form."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

from campaigns.results.analysis import Z95, analyze_case, analyze_chunk, summarize, wilson


def test_wilson_closed_form():
    # k = n: centre +- half = (n + z^2/2 -/+ z^2/2) / (n + z^2) -> [n / (n + z^2), 1]
    n = 10
    lo, hi = wilson(n, n)
    assert lo == pytest.approx(n / (n + Z95**2), rel=1e-14) and hi == pytest.approx(1.0)
    # k = 0 mirrors it
    lo, hi = wilson(0, n)
    assert lo == pytest.approx(0.0, abs=1e-15)
    assert hi == pytest.approx(Z95**2 / (n + Z95**2), rel=1e-14)
    # 195/200 (the paper's MC1 count): the textbook expression
    k, n, z = 195, 200, Z95
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert wilson(k, n) == pytest.approx((c - h, c + h), rel=1e-14)
    assert wilson(195, 200) == pytest.approx((0.9428216595933581, 0.9892752803482388),
                                             rel=1e-13)
    # and SciPy's implementation as an independent oracle
    for k, n in [(0, 7), (3, 7), (177, 200), (200, 200)]:
        ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert wilson(k, n) == pytest.approx((ci.low, ci.high), rel=1e-12, abs=1e-15)
    # k = n/2 is symmetric about 1/2
    lo, hi = wilson(50, 100)
    assert lo + hi == pytest.approx(1.0, rel=1e-14)
    assert all(math.isnan(x) for x in wilson(0, 0))


def _profile(cmds, segs):
    return np.concatenate([np.full(s, c, float) for c, s in zip(cmds, segs, strict=True)])


def test_converged_case_and_settle_step():
    r = _profile([100.0, 110.0], [40, 60])
    y = r.copy()
    y[:10] = 80.0             # out of band at start
    y[40:47] = 100.0          # step: out of the 110 N band for 7 steps
    m = analyze_case(y, r, [40, 60], tol=0.01, window=20)
    assert m["status"] == "converged" and m["converged"]
    assert m["segment_converged"] == [True, True]
    assert m["settle_step"] == 47
    assert m["segment_settle_steps"] == [10, 7]
    assert m["final_abs_error_N"] == 0.0 and m["max_abs_error_late_N"] == 0.0


def test_band_edge_and_window():
    r = np.full(50, 100.0)
    y = r + 1.0               # exactly 1 %: inside
    assert analyze_case(y, r, [50], tol=0.01, window=50)["converged"]
    y[20] = 101.5             # outside, but before the window
    m = analyze_case(y, r, [50], tol=0.01, window=20)
    assert m["converged"] and m["settle_step"] == 21
    m = analyze_case(y, r, [50], tol=0.01, window=30)
    assert m["status"] == "not_converged" and m["max_abs_error_late_N"] == pytest.approx(1.5)


def test_first_segment_failing_fails_the_case():
    r = _profile([100.0, 110.0], [30, 30])
    y = r.copy()
    y[25:30] = 90.0
    m = analyze_case(y, r, [30, 30], tol=0.01, window=10)
    assert m["status"] == "not_converged" and m["segment_converged"] == [False, True]
    assert m["settle_step"] == 30


def test_nonfinite_and_burnout():
    r = np.full(40, 100.0)
    y = r.copy()
    y[5] = np.nan
    assert analyze_case(y, r, [40], tol=0.01, window=10)["status"] == "nonfinite"
    assert analyze_case(r, r, [40], tol=0.01, window=10, nonfinite=True)["status"] == "nonfinite"
    y = r.copy()
    y[30:] = np.nan           # burnt out at 30
    m = analyze_case(y, r, [40], tol=0.01, window=10, burnout_step=30)
    assert m["status"] == "burnout" and not m["converged"]
    m = analyze_case(y, r, [40], tol=0.01, window=10, burnout_step=30, stop_at_burnout=True)
    assert m["status"] == "converged" and m["n_steps_valid"] == 30 and m["settle_step"] == 0
    # burnout step reported as the last finite step is read the same way
    m = analyze_case(y, r, [40], tol=0.01, window=10, burnout_step=29, stop_at_burnout=True)
    assert m["status"] == "converged" and m["n_steps_valid"] == 30
    # NaN before the reported burnout is a non-finite case
    y[10] = np.inf
    m = analyze_case(y, r, [40], tol=0.01, window=10, burnout_step=30, stop_at_burnout=True)
    assert m["status"] == "nonfinite"


def test_never_settles():
    r = np.full(30, 100.0)
    y = np.full(30, 90.0)
    m = analyze_case(y, r, [30], tol=0.01, window=5)
    assert m["settle_step"] == -1 and m["final_abs_error_N"] == pytest.approx(10.0)


def test_chunk_feasible_and_summary():
    segs = [20, 20]
    cases = pd.DataFrame({
        "case_id": [0, 1, 2, 3],
        "commands_N": [[100.0, 110.0]] * 3 + [[100.0, 140.0]],
        "segment_steps": [segs] * 4,
        "thrust_min_N": [80.0, 80.0, 80.0, 80.0],
        "thrust_max_N": [130.0, 130.0, 130.0, 130.0],
        "burnout_step": [-1, -1, -1, -1],
        "nonfinite": [False, False, True, False],
    })
    r = np.stack([_profile(c, segs) for c in cases["commands_N"]])
    y = r.copy()
    y[1, 35:] = 100.0
    y[3, 20:] = 130.0
    out = analyze_chunk(cases, y, r, tol=0.01, window=10)
    assert out["status"].tolist() == ["converged", "not_converged", "nonfinite",
                                      "not_converged"]
    assert out["feasible"].tolist() == [True, True, True, False]
    assert out["converged"].dtype == bool and out["settle_step"].dtype == np.int64
    s = summarize(out, "synthetic")
    assert s["cases"] == 4 and s["converged"] == 1 and s["rate"] == 0.25
    assert s["feasible_cases"] == 3 and s["rate_feasible"] == pytest.approx(1 / 3)
    assert s["ci95"] == pytest.approx(list(wilson(1, 4)))
    assert s["settle_step_median"] == 0.0
    assert s["statuses"] == {"converged": 1, "not_converged": 2, "nonfinite": 1, "unstart": 0,
                             "burnout": 0}
    empty = summarize(out.iloc[:0], "none")
    assert empty["rate"] is None and empty["ci95"] == [None, None]
