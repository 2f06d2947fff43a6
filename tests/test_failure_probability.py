"""The failure margin and ``sfrj reliability`` (campaigns/studies/reliability.py, docs/contracts.md §8,
issue "Rare failures") against their slow twins.

1. ``margin`` (campaigns.results.analysis.analyze_case): ``converged == (margin <= 0)`` exactly, on
   synthetic cases placed on the band's edge (err == tol * r to the last bit, one ulp either
   side), with NaN, burnout, unstart, a zero command and short segments; and on the 20,000-case
   table of 3.
2. Subset simulation (and cross-entropy importance sampling) on analytic limit states in standard normal space with known answers:
   linear (P_f = Phi(-beta), beta = 2 ... 5) and a sphere (P_f = chi2.sf(r^2, d)). One seeded
   run each: within 3 of its own reported CoV of the truth. 40 seeded runs at P_f = 1.0e-6: the
   scatter's CoV within [0.6, 1.6] x the median reported one (the levels are taken as
   uncorrelated in the reported CoV: it should neither hide nor inflate the scatter), the mean's
   bias below half that CoV (subset simulation's bias is O(1/n), negative: -10 % measured over
   these 40 seeds at n = 2000), CoV <= 0.3 from <= 2e4 evaluations (the issue's goal).
3. The engine: both methods' estimates on a real product event with P_f ~ 1.4e-2 (pi on MC1 failing to
   deliver 100 N, infeasible commands counted) against brute force on 20,000 cases, within 2
   combined standard errors; the same spec and seed give bitwise the same estimate in another
   folder, and after a kill mid-batch the rerun resumes (every case once) to the same estimate.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2, norm

from campaigns.core.errors import BadInput
from campaigns.results import analysis
from campaigns.sampling.standard import standard_space
from campaigns.studies.reliability import importance_sampling, subset_simulation

# ----------------------------------------------------------------------------- 1. the margin


def _cases(rng):
    """Synthetic (thrust, command, segments, kwargs) on and around the band's edge."""
    tol, out = 0.01, []
    for _ in range(300):
        n = int(rng.integers(4, 30))
        cmd = np.repeat(rng.uniform(50, 200, 2), [n // 2, n - n // 2])
        band = tol * np.abs(cmd)
        err = band * rng.choice([0.5, 1.0, 1.0, 1.5], size=n)   # inside, on, outside the edge
        y = cmd + rng.choice([-1.0, 1.0], size=n) * err
        k = int(rng.integers(n))
        y[k] = np.nextafter(y[k], rng.choice([-np.inf, np.inf]))  # one ulp off the edge
        kw = {}
        r = rng.random()
        if r < 0.05:
            y[int(rng.integers(n))] = np.nan
        elif r < 0.10:
            kw["burnout_step"] = int(rng.integers(n))
        elif r < 0.15:
            kw["burnout_step"], kw["stop_at_burnout"] = int(rng.integers(n)), True
        elif r < 0.20:
            kw["unstart_steps"] = 1
        elif r < 0.25:
            cmd[:n // 2] = 0.0
            y[:n // 2] = rng.choice([0.0, 1e-300], size=n // 2)
        out.append((y, cmd, [n // 2, n - n // 2], kw))
    return out


def test_converged_is_margin_not_above_zero_exactly():
    rng = np.random.default_rng(5)
    seen = {"converged": 0, "not": 0, "inf": 0}
    for y, cmd, seg, kw in _cases(rng):
        for window in (1, 3, 50):
            a = analysis.analyze_case(y, cmd, seg, tol=0.01, window=window, **kw)
            assert a["converged"] == (a["margin"] <= 0), (y, cmd, seg, kw, window, a)
            seen["converged" if a["converged"] else "not"] += 1
            seen["inf"] += a["margin"] == math.inf
            if a["status"] in ("nonfinite", "unstart", "burnout"):
                assert a["margin"] == math.inf
    assert min(seen.values()) > 20, seen  # every branch is exercised


def test_margin_on_the_edge_to_the_last_bit():
    cmd = np.full(6, 100.0)
    edge = cmd + 0.01 * 100.0                                  # err == tol * r exactly
    a = analysis.analyze_case(edge, cmd, [6], tol=0.01, window=3)
    assert a["converged"] and a["margin"] == 0.0
    up = edge.copy()
    up[-1] = np.nextafter(up[-1], np.inf)
    b = analysis.analyze_case(up, cmd, [6], tol=0.01, window=3)
    assert not b["converged"] and b["margin"] > 0
    # relative: the worst late error less the band, over the command
    y = cmd + np.array([9.0, 5.0, 0.2, 0.5, -0.3, 0.1])
    c = analysis.analyze_case(y, cmd, [6], tol=0.01, window=3)
    assert c["margin"] == pytest.approx((0.5 - 1.0) / 100.0, rel=1e-12)


# ----------------------------------------------------------------------------- 2. analytic


def _linear(beta, d):
    return lambda u: u.sum(axis=1) / math.sqrt(d) - beta


@pytest.mark.parametrize("beta", [2.0, 3.0, 4.0, 5.0])
def test_linear_limit_state_within_its_cov(beta):
    r = subset_simulation(_linear(beta, 2), 2, n=2000, p0=0.1, max_levels=12, seed=1)
    exact = norm.cdf(-beta)
    assert not r.bound and 0 < r.cov < 0.35
    assert abs(r.pf / exact - 1.0) <= 3 * r.cov, (r.pf, exact, r.cov)
    assert r.design_point_margin > 0
    # the most probable failure point lies near the true one, beta (1, 1) / sqrt 2
    assert np.linalg.norm(r.design_point_u) == pytest.approx(beta, abs=0.5)


def test_curved_limit_state_within_its_cov():
    """Failure outside a sphere of radius 5.5 in 3 dimensions: chi2.sf(30.25, 3) = 1.4e-6."""
    r = subset_simulation(lambda u: (u ** 2).sum(axis=1) - 5.5 ** 2, 3, n=2000, p0=0.1,
                          max_levels=12, seed=2)
    exact = chi2.sf(5.5 ** 2, 3)
    assert abs(r.pf / exact - 1.0) <= 3 * r.cov, (r.pf, exact, r.cov)


def test_cov_against_repeated_runs_at_1e_6():
    beta = norm.isf(1e-6)
    runs = [subset_simulation(_linear(beta, 2), 2, n=2000, p0=0.1, max_levels=12, seed=s)
            for s in range(40)]
    pf = np.array([r.pf for r in runs])
    reported = float(np.median([r.cov for r in runs]))
    emp = pf.std(ddof=1) / pf.mean()
    assert 0.6 * reported <= emp <= 1.6 * reported, (emp, reported)
    # the bias (O(1/n), negative: -10 % measured over these seeds) is below half the scatter
    assert abs(pf.mean() / 1e-6 - 1.0) <= 0.5 * reported, pf.mean()
    assert reported <= 0.3 and max(r.n_evaluations for r in runs) <= 20_000


@pytest.mark.parametrize("beta", [2.0, 3.5, 5.0])
def test_importance_sampling_on_the_linear_limit_state(beta):
    """Cross-entropy importance sampling: one seeded run within 3 of its CoV of Phi(-beta)
    (d = 4), and at 1e-6 the scatter of 20 seeds within [0.6, 1.6] x the reported CoV with a
    bias below half of it (the estimator is unbiased for a fixed shift; observed +0.1 %)."""
    r = importance_sampling(_linear(beta, 4), 4, n=2000, p0=0.1, max_levels=12, seed=1)
    exact = norm.cdf(-beta)
    assert not r.bound and abs(r.pf / exact - 1.0) <= 3 * r.cov, (r.pf, exact, r.cov)
    assert np.linalg.norm(r.design_point_u) == pytest.approx(beta, abs=0.5)
    if beta == 5.0:
        b6 = norm.isf(1e-6)
        runs = [importance_sampling(_linear(b6, 2), 2, n=2000, p0=0.1, seed=s)
                for s in range(20)]
        pf = np.array([x.pf for x in runs])
        reported = float(np.median([x.cov for x in runs]))
        assert 0.6 * reported <= pf.std(ddof=1) / pf.mean() <= 1.6 * reported
        assert abs(pf.mean() / 1e-6 - 1.0) <= 0.5 * reported
        assert max(x.n_evaluations for x in runs) <= 10_000


def test_no_failure_gives_a_bound_and_seeds_repeat():
    g = lambda u: -1.0 - (u ** 2).sum(axis=1)  # noqa: E731 - never fails
    r = subset_simulation(g, 2, n=500, p0=0.1, max_levels=4, seed=3)
    assert r.bound and r.cov == math.inf and 0 < r.pf < 1e-3
    assert r.summary()["cov"] is None
    a = subset_simulation(_linear(3.0, 2), 2, n=1000, p0=0.2, seed=9)
    b = subset_simulation(_linear(3.0, 2), 2, n=1000, p0=0.2, seed=9)
    assert a.pf == b.pf and np.array_equal(a.u, b.u)
    assert subset_simulation(_linear(3.0, 2), 2, n=1000, p0=0.2, seed=10).pf != a.pf


def test_bad_options_and_specs_are_refused():
    from campaigns import api
    from campaigns.studies.reliability import check_options

    for args, field in [(("form", 2000, 0.1, 8, 0), "--method"), (("subset", 50, 0.1, 8, 0), "--n"), (("subset", 10**9, 0.1, 8, 0), "--n"),
                        (("subset", 2000, 0.3, 8, 0), "--p0"), (("subset", 2000, 0.1, 0, 0),
                                                                "--max-levels"),
                        (("subset", 2005, 0.1, 8, 0), "--n"), (("subset", 2000, 0.15, 8, 0), "--p0")]:
        with pytest.raises(BadInput) as exc:
            check_options(*args)
        assert exc.value.field == field
    with pytest.raises(BadInput) as exc:
        standard_space(api.resolve("mc-altitude-thrust"))
    assert exc.value.field == "commands.rule"
    # a folder that is not this run's is refused before any work, and left as it was
    from campaigns.studies.reliability import run_reliability

    with pytest.raises(BadInput) as exc:
        run_reliability("mc-alpha-eta", Path(__file__).parent, n=100)
    assert exc.value.field == "--out"
    space = standard_space(api.resolve("mc-alpha-eta"))
    assert space.names == ["alpha", "eta_c"]
    x, clipped = space.to_physical(np.array([[0.0, 0.0], [1.0, -2.0], [0.0, 6.0]]))
    np.testing.assert_allclose(x[:2], [[4.44e-7, 0.75], [4.44e-7 + 4.44e-8, 0.65]], rtol=1e-12)
    assert list(clipped) == [False, False, True] and x[2, 1] == 1.0  # eta_c's edge


# ----------------------------------------------------------------------------- 3. the engine

#: pi on MC1 at 60 steps, infeasible commands counted: "the engine does not deliver 100 N"
OVER = {"controller": "pi", "steps": 60, "convergence": {"window": 20}}


@pytest.mark.slow
def test_engine_estimate_against_brute_force(tmp_path):
    import campaigns
    from campaigns.studies.reliability import run_reliability

    s = run_reliability("mc-alpha-eta", tmp_path / "rel", n=1000, p0=0.1, max_levels=4,
                        seed=0, feasible_only=False, overrides=OVER)
    imp = run_reliability("mc-alpha-eta", tmp_path / "imp", method="importance", n=1000,
                          p0=0.1, max_levels=4, seed=0, feasible_only=False, overrides=OVER)
    # chunk 100 = n p0: the batches of the estimate's program (one compiled program for both)
    brute = campaigns.run("mc-alpha-eta", out=tmp_path / "bf", progress=False, cases=20_000,
                          seed=11, histories="none", chunk=100, **OVER).cases
    # the case table's margin column is its convergence, exactly (1.)
    assert brute["margin"].dtype == np.float64
    np.testing.assert_array_equal(brute["converged"].to_numpy(),
                                  (brute["margin"] <= 0).to_numpy())
    p = float((~brute["converged"]).mean())
    se = math.sqrt(p * (1 - p) / len(brute))
    assert 5e-3 < p < 5e-2 and not s["bound"]
    for est in (s, imp):
        assert not est["bound"]
        assert abs(est["pf"] - p) <= 2 * math.hypot(se, est["cov"] * est["pf"]), (est, p)
    # where it fails: the low-thrust corner (low alpha and eta_c make 100 N unreachable)
    assert s["design_point_u"][0] < 0 and s["design_point_u"][1] < 0
    pts = json.loads((tmp_path / "rel" / "reliability.json").read_text())
    assert pts["n_cases"] == s["n_evaluations"] and (tmp_path / "rel" / "figures" /
                                                     "levels.png").is_file()
    import pandas as pd

    table = pd.read_parquet(tmp_path / "rel" / "points.parquet")
    assert len(table) == s["n_evaluations"]
    # infeasible cases counted: the event is the margin alone
    np.testing.assert_array_equal(table["failed"], table["margin"] > 0)


def test_same_seed_same_estimate_and_resume_after_a_kill(tmp_path, env):
    """A run killed inside its first batch (the runner's documented fault hook, a real
    SIGKILL), then run again on the same folder, gives bitwise the estimate of an uninterrupted
    run in another folder; every batch's campaign holds each case once."""
    from campaigns import api

    # n p0 = 100 cases per batch: the program of test_engine_estimate_against_brute_force
    # (from the suite's persistent cache when that test ran first)
    args = ["reliability", "mc-alpha-eta", "--n", "1000", "--max-levels", "2", "--json",
            "--count-infeasible", "--controller", "pi", "--set", "steps=60",
            "--set", "convergence.window=20"]

    def run(out, **extra):
        e = dict(env, **extra)
        return subprocess.run([sys.executable, "-m", "campaigns.cli", *args, "--out", str(out)],
                              capture_output=True, text=True, env=e, timeout=600)

    killed = run(tmp_path / "k", SFRJ_FAULT_KILL_CHUNK=f"6:{tmp_path / 'marker'}")
    assert killed.returncode == -9, killed.stderr[-2000:]
    assert json.loads((tmp_path / "k" / "reliability.json").read_text())["complete"] is False
    again = run(tmp_path / "k")
    clean = run(tmp_path / "c")
    assert again.returncode == 0 and clean.returncode == 0, again.stderr[-2000:]
    a, b = (json.loads(p.stdout.strip().splitlines()[-1]) for p in (again, clean))
    for key in ("pf", "cov", "levels", "design_point_u", "n_cases"):
        assert a[key] == b[key], key
    for call in sorted((tmp_path / "k" / "calls").glob("[0-9][0-9][0-9][0-9]")):
        ids = api.load(call).cases["case_id"].to_numpy()
        assert len(ids) == len(set(ids)) == api.load(call).spec["cases"]
    # another spec on that folder is refused, nothing written
    other = subprocess.run([sys.executable, "-m", "campaigns.cli", *args[:-2], "--set",
                            "convergence.window=10", "--out", str(tmp_path / "k")],
                           capture_output=True, text=True, env=env, timeout=600)
    assert other.returncode == 2 and "--out" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1


def test_the_copula_maps_the_standard_space():
    """With ``[correlation]`` the point u maps through L u (Cholesky of the matrix) then each
    law's quantile: the normal scores of x are L u (round-off), so their correlation over many
    points is the matrix (within 3 / sqrt(n))."""
    from scipy.special import ndtri

    from campaigns import api

    spec = api.resolve("mc-alpha-eta", {"correlation": {"params": ["alpha", "eta_c"],
                                                         "matrix": [[1.0, -0.5], [-0.5, 1.0]]}})
    space = standard_space(spec)
    u = np.random.default_rng(4).standard_normal((20_000, 2))
    x, clipped = space.to_physical(u)
    z = np.column_stack([ndtri(law.cdf(x[:, j])) for j, law in enumerate(space.laws)])
    keep = ~clipped
    Lu = u @ np.linalg.cholesky([[1.0, -0.5], [-0.5, 1.0]]).T
    np.testing.assert_allclose(z[keep], Lu[keep], rtol=1e-9, atol=1e-9)
    assert np.corrcoef(z[keep].T)[0, 1] == pytest.approx(-0.5, abs=3 / math.sqrt(len(u)))
