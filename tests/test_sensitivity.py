"""Global sensitivity (campaigns/results/indices.py, docs/studies.md §4): the slow twins are the
analytic Sobol' indices of the Ishigami function, SALib and SciPy called directly on the same
data, and one small real campaign through the CLI."""

import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import cli, last_json, sfrj

from campaigns.core.errors import BadInput
from campaigns.results.indices import (
    MIN_ROWS,
    given_data_problem,
    pawn_slices,
    sensitivity,
    sobol_problem_for,
    to_json,
)

A, B = 7.0, 0.1
NAMES = ["x1", "x2", "x3"]
ISHIGAMI = {"num_vars": 3, "names": NAMES, "bounds": [[-np.pi, np.pi]] * 3}


def ishigami_indices(a=A, b=B):
    """Analytic first-order and total Sobol' indices of the Ishigami function
    (Sobol' & Levitan 1999): V = a²/8 + bπ⁴/5 + b²π⁸/18 + 1/2, V1 = (1 + bπ⁴/5)²/2, V2 = a²/8,
    V13 = b²π⁸ (1/18 - 1/50); S = (V1, V2, 0)/V, ST = (V1 + V13, V2, V13)/V."""
    v = a**2 / 8 + b * np.pi**4 / 5 + b**2 * np.pi**8 / 18 + 0.5
    v1, v2 = 0.5 * (1 + b * np.pi**4 / 5) ** 2, a**2 / 8
    v13 = b**2 * np.pi**8 * (1 / 18 - 1 / 50)
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def test_analytic_values_are_the_published_ones():
    s1, st = ishigami_indices()
    np.testing.assert_allclose(s1, [0.3139, 0.4424, 0.0], atol=5e-5)
    np.testing.assert_allclose(st, [0.5576, 0.4424, 0.2437], atol=5e-5)


def _case_table(X, y, shuffle_seed=None):
    df = pd.DataFrame(X, columns=NAMES)
    df.insert(0, "case_id", np.arange(len(df)))
    df["y"] = y
    df["label"] = "text"              # a non-numeric column
    if shuffle_seed is not None:       # the function must put a design back in case-id order
        df = df.sample(frac=1.0, random_state=shuffle_seed).reset_index(drop=True)
    return df


@pytest.fixture(scope="module")
def saltelli_table():
    from SALib.sample import sobol as sobol_sample
    from SALib.test_functions import Ishigami

    n = 4096
    X = sobol_sample.sample(ISHIGAMI, n, calc_second_order=False, seed=1)
    y = Ishigami.evaluate(X, A=A, B=B)
    return n, X, y, _case_table(X, y, shuffle_seed=3)


def test_sobol_reproduces_the_analytic_ishigami_indices(saltelli_table):
    # Tolerance from N: with N = 4096 base samples (N (D + 2) = 20480 rows) SALib's bootstrap
    # 95 % half-widths are 0.025-0.033 for S1 and 0.011-0.047 for ST (iid resampling: ~1.96
    # sigma / sqrt(N) with sigma ~ 1-1.5 for the normalized Ishigami output); the scrambled
    # Sobol' points converge faster than that (measured errors <= 0.002 over seeds 1-3), so
    # each index must lie within its own half-width of the analytic value, and within 0.03.
    n, _, _, df = saltelli_table
    r = sensitivity(df, "y", "sobol", inputs=NAMES, sampling="saltelli").set_index("input")
    r = r.loc[NAMES]
    s1, st = ishigami_indices()
    assert r.attrs["base_samples"] == n and r.attrs["used"] == n * 5
    err_s1, err_st = np.abs(r["S1"].to_numpy() - s1), np.abs(r["index"].to_numpy() - st)
    assert np.all(err_s1 <= r["S1_conf"].to_numpy()) and np.all(err_s1 < 0.03), err_s1
    assert np.all(err_st <= r["conf"].to_numpy()) and np.all(err_st < 0.03), err_st
    assert r.loc["x1", "rank"] == 1 and r.loc["x3", "rank"] == 3   # ST: 0.56 > 0.44 > 0.24


def test_sobol_is_salib_bitwise(saltelli_table):
    from SALib.analyze import sobol

    _, _, y, df = saltelli_table
    before = np.random.get_state()
    for seed in (0, 5):
        state = np.random.get_state()
        r = sensitivity(df, "y", "sobol", inputs=NAMES, sampling="saltelli",
                        seed=seed).set_index("input").loc[NAMES]
        # the global generator is left as it was
        assert all(np.array_equal(a, b) for a, b in zip(np.random.get_state(), state,
                                                        strict=True))
        if seed == 0:  # SALib draws seed 0's bootstrap from the global generator
            np.random.seed(0)
        d = sobol.analyze(sobol_problem_for(NAMES), y, calc_second_order=False, seed=seed)
        for ours, theirs in (("S1", "S1"), ("S1_conf", "S1_conf"), ("index", "ST"),
                             ("conf", "ST_conf")):
            assert np.array_equal(r[ours].to_numpy(), np.asarray(d[theirs])), ours
    np.random.set_state(before)  # this test's direct call reseeded it


def test_sobol_refusals(saltelli_table):
    _, _, _, df = saltelli_table
    with pytest.raises(BadInput, match="--method.*saltelli"):
        sensitivity(df, "y", "sobol", inputs=NAMES)                 # no design named
    with pytest.raises(BadInput, match="--method.*N \\(D \\+ 2\\) rows"):
        sensitivity(df[df["case_id"] < 1001],
                    "y", "sobol", inputs=NAMES, sampling="saltelli")
    with pytest.raises(BadInput, match="--method.*ids 0..n-1"):
        sensitivity(df[df["case_id"] != 7], "y", "sobol", inputs=NAMES, sampling="saltelli")
    bad = df.assign(y=np.where(df["case_id"] == 11, np.nan, df["y"]))
    with pytest.raises(BadInput, match="--output.*every case.*1 of 20480"):
        sensitivity(bad, "y", "sobol", inputs=NAMES, sampling="saltelli")


def _given_data(n=1000, seed=0):
    from SALib.test_functions import Ishigami

    X = np.random.default_rng(seed).uniform(-np.pi, np.pi, (n, 3))
    return X, Ishigami.evaluate(X, A=A, B=B)


def test_pawn_and_rbd_fast_on_ishigami_rank_and_match_salib():
    from SALib.analyze import pawn, rbd_fast

    X, y = _given_data()
    df = _case_table(X, y)
    problem = given_data_problem(X, NAMES)
    assert problem["bounds"] == [[X[:, j].min(), X[:, j].max()] for j in range(3)]
    s1, _ = ishigami_indices()

    r = sensitivity(df, "y", "rbd_fast", inputs=NAMES, seed=4).set_index("input").loc[NAMES]
    d = rbd_fast.analyze(problem, X, y, M=10, seed=4)
    assert np.array_equal(r["index"].to_numpy(), np.asarray(d["S1"], float))
    assert np.array_equal(r["conf"].to_numpy(), np.asarray(d["S1_conf"], float))
    assert set(r.index[r["rank"] <= 2]) == {"x1", "x2"}
    # RBD-FAST estimates S1 itself: at N = 1000 its bootstrap 95 % half-width is 0.03-0.07;
    # the analytic S1 lies inside it (measured on data seeds 0-4)
    assert np.all(np.abs(r["index"].to_numpy() - s1) <= r["conf"].to_numpy())

    r = sensitivity(df, "y", "pawn", inputs=NAMES, seed=4).set_index("input").loc[NAMES]
    assert r.attrs["slices"] == pawn_slices(1000) == 10
    d = pawn.analyze(problem, X, y, S=10, seed=4)
    for col in ("minimum", "maximum", "CV"):
        assert np.array_equal(r[col].to_numpy(), d[col])
    assert np.array_equal(r["index"].to_numpy(), d["median"])
    # PAWN is moment-free (no analytic value to meet): x3 acts only through its interaction
    # with x1, so its median KS distance is the smallest (0.10-0.12 against >= 0.2 for x1, x2)
    assert set(r.index[r["rank"] <= 2]) == {"x1", "x2"}


#: runs SALib's delta in a subprocess with one OpenBLAS thread: delta evaluates ~5000 small
#: kernel densities, ~15x slower with OpenBLAS's threads on a loaded 2-core machine (the reason
#: `sfrj results sensitivity` sets OPENBLAS_NUM_THREADS=1 before NumPy loads)
_DELTA_SCRIPT = r"""
import json, sys
import numpy as np
from SALib.analyze import delta
from SALib.test_functions import Ishigami
from campaigns.results.indices import given_data_problem, sensitivity
import pandas as pd
X = np.random.default_rng(0).uniform(-np.pi, np.pi, (1000, 3))
y = Ishigami.evaluate(X, A=7.0, B=0.1)
df = pd.DataFrame(X, columns=["x1", "x2", "x3"]).assign(y=y)
r = sensitivity(df, "y", "delta", inputs=["x1", "x2", "x3"], seed=6).set_index("input")
r = r.loc[["x1", "x2", "x3"]]
import warnings
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    d = delta.analyze(given_data_problem(X, ["x1", "x2", "x3"]), X, y, seed=6)
print(json.dumps({"ours": {c: r[c].tolist() for c in r.columns},
                  "salib": {k: np.asarray(d[k]).tolist() for k in
                            ("delta_raw", "delta_raw_conf", "S1", "S1_conf",
                             "delta_balanced", "delta_balanced_conf")}}))
"""


def test_delta_on_ishigami_ranks_and_matches_salib():
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", _DELTA_SCRIPT], env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = last_json(p.stdout)
    ours, salib = out["ours"], out["salib"]
    # the same numbers, bitwise (JSON keeps a float's repr, so its exact value)
    for mine, theirs in (("index", "delta_raw"), ("conf", "delta_raw_conf"), ("S1", "S1"),
                         ("S1_conf", "S1_conf"), ("delta_balanced", "delta_balanced"),
                         ("delta_balanced_conf", "delta_balanced_conf")):
        assert ours[mine] == salib[theirs], mine
    # delta's S1 (first order from the given data) ranks x1, x2 above x3 (analytic 0.31, 0.44,
    # 0; measured 0.29-0.33, 0.31-0.34, <= 0.023 on data seeds 0-4), and so does delta itself
    s1 = ours["S1"]
    assert min(s1[0], s1[1]) > 0.2 > 0.05 > s1[2]
    assert min(ours["index"][0], ours["index"][1]) > ours["index"][2]


def test_mcf_finds_the_one_input_failure_depends_on():
    from scipy.stats import ks_2samp

    rng = np.random.default_rng(2)
    n = 300
    X = rng.uniform(0.0, 1.0, (n, 3))
    failed = X[:, 1] + 0.05 * rng.standard_normal(n) > 0.75   # depends on u2 alone
    df = pd.DataFrame(X, columns=["u1", "u2", "u3"]).assign(converged=~failed)
    r = sensitivity(df, "converged", inputs=["u1", "u2", "u3"])
    assert r.attrs["method"] == "mcf"                       # the default for a boolean output
    assert r.attrs["n_true"] == int((~failed).sum()) and r.attrs["n_false"] == int(failed.sum())
    top = r.iloc[0]
    assert top["input"] == "u2" and top["rank"] == 1 and top["pvalue"] < 1e-20
    assert top["separates"] and not r["separates"].iloc[1:].any()
    assert top["median_false"] > top["median_true"]
    for row in r.itertuples(index=False):                    # scipy's own numbers
        j = ["u1", "u2", "u3"].index(row.input)
        ks = ks_2samp(X[~failed, j], X[failed, j])
        assert (row.index, row.pvalue) == (ks.statistic, ks.pvalue)


def test_settle_step_of_failed_cases_is_missing_and_reported():
    X, y = _given_data(n=60, seed=1)
    conv = y > -2.0
    df = _case_table(X, y).assign(converged=conv,
                                  settle_step=np.where(conv, np.round(10 + 3 * X[:, 0]), -1))
    df.loc[0, "settle_step"] = 12         # in the band at the end, yet not converged
    df.loc[0, "converged"] = False
    r = sensitivity(df, "settle_step", inputs=NAMES)
    k = int((~df["converged"]).sum())
    assert (r.attrs["used"], r.attrs["dropped"]) == (60 - k, k)
    assert r.attrs["dropped_reason"] == "settle_step of a case that did not converge"
    assert r.iloc[0]["input"] == "x1"
    js = json.loads(json.dumps(to_json(r)))
    assert js["dropped"] == k and [row["input"] for row in js["results"]][0] == "x1"


def test_bad_input_is_refused():
    X, y = _given_data(n=100)
    df = _case_table(X, y).assign(flag=True, lists=[[1.0]] * 100, x4=1.0)
    cases = [
        (dict(output="y", method="morris", inputs=NAMES), "--method.*one of pawn"),
        (dict(output="nope", inputs=NAMES), "--output.*numeric or boolean case column"),
        (dict(output="label", inputs=NAMES), "--output.*it holds"),
        (dict(output="lists", inputs=NAMES), "--output.*it holds"),
        (dict(output="flag", inputs=NAMES), "--output.*varies.*all 100 are 1"),
        (dict(output="y", inputs=["x1", "zz"]), "--inputs.*'zz'"),
        (dict(output="y", inputs=["x1", "y"]), "--inputs.*other than --output"),
        (dict(output="y", inputs="x1,x1"), "--inputs.*distinct"),
        (dict(output="y", inputs=["x4"]), "--inputs.*vary"),
        (dict(output="y"), "--inputs.*case table on its own"),
        (dict(output="y", method="mcf", inputs=NAMES), "--output.*boolean case column"),
        (dict(output="y", inputs=NAMES, seed=-1), "--seed"),
    ]
    for kw, pattern in cases:
        with pytest.raises(BadInput, match=pattern):
            sensitivity(df, **kw)
    few = df.iloc[:MIN_ROWS["rbd_fast"] - 1]
    with pytest.raises(BadInput, match="--output.*at least 50 usable rows.*49 of 49"):
        sensitivity(few, "y", "rbd_fast", inputs=NAMES)


# --- one small real campaign, end to end through the CLI ---------------------------------------


@pytest.fixture(scope="module")
def tiny(env, tmp_path_factory):
    """mc-alpha-eta, 24 cases x 80 steps, dmac-paper, no histories (12/24 converge)."""
    out = tmp_path_factory.mktemp("sens") / "tiny"
    sfrj(env, "campaign", "run", "mc-alpha-eta", "--controller", "dmac-paper", "--cases", "24",
         "--set", "steps=80", "--histories", "none", "--out", str(out), "--no-progress")
    return out


def test_cli_end_to_end(tiny, tmp_path):
    from scipy.stats import ks_2samp

    from campaigns.api import load

    png = tmp_path / "mcf.png"
    p = cli("results", "sensitivity", str(tiny), "--output", "converged", "--json",
             "--plot", str(png))
    js = last_json(p.stdout)
    assert js["method"] == "mcf" and js["inputs"] == ["alpha", "eta_c"]
    assert js["rows"] == js["used"] == 24 and js["dropped"] == 0 and js["plot"] == str(png)
    assert 0 < js["n_false"] < 24 and js["n_true"] + js["n_false"] == 24
    assert [row["rank"] for row in js["results"]] in ([1, 2], [1, 1])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    c = load(tiny)
    ok = c.cases["converged"].to_numpy(bool)
    for row in js["results"]:                              # scipy on the case table directly
        x = c.cases[row["input"]].to_numpy()
        ks = ks_2samp(x[ok], x[~ok])
        assert (row["index"], row["pvalue"]) == (ks.statistic, ks.pvalue)

    # pawn on the binary outcome: the same numbers as Campaign.sensitivity in this process
    p = cli("results", "sensitivity", str(tiny), "--output", "converged", "--method",
             "pawn", "--json")
    js = last_json(p.stdout)
    r = c.sensitivity("converged", method="pawn")
    assert js["slices"] == 2 and [row["index"] for row in js["results"]] == r["index"].tolist()

    # the printed table: a header line, then one row per input
    p = cli("results", "sensitivity", str(tiny), "--output", "final_abs_error_N")
    lines = p.stdout.strip().splitlines()
    assert lines[0].startswith("mc-alpha-eta: pawn sensitivity of final_abs_error_N")
    assert lines[1].split()[:3] == ["input", "index", "rank"] and len(lines) >= 4


def test_cli_refusals(tiny):
    def refused(*args, field):
        p = cli("results", "sensitivity", str(tiny), *args, rc=2)
        err = p.stderr.strip().splitlines()
        assert len(err) == 1 and field in err[0] and "Traceback" not in p.stderr, p.stderr
        return err[0]

    # zero variance: no case is non-finite (the same refusal as converged on a 200/200 run)
    assert "varies" in refused("--output", "nonfinite", field="--output")
    # 12 converged cases: too few settle steps for pawn (20 rows)
    msg = refused("--output", "settle_step", field="--output")
    assert "at least 20 usable rows" in msg and "12 dropped" in msg
    # (the other refusals are the same BadInput, tested in process above)
    assert "saltelli" in refused("--output", "converged", "--method", "sobol", field="--method")
    refused("--output", "converged", "--plot", "out.svg", field="--plot")


def test_sobol_on_a_real_saltelli_campaign_equals_salib(tmp_path):
    """End to end: a ``sampling = "saltelli"`` campaign (docs/studies.md §2) analysed by
    ``--method sobol`` equals SALib's own ``sobol.analyze`` on its outputs in case-id order,
    bitwise (the design's problem and row order are the analysis's)."""
    from SALib.analyze import sobol

    import campaigns
    from campaigns.specs.fields import saltelli_problem

    c = campaigns.run("mc-alpha-eta", out=tmp_path / "salt", cases=32, steps=60,
                      histories="none", sampling="saltelli", convergence={"window": 10},
                      progress=False)
    assert c.spec["sampling"] == "saltelli" and len(c.cases) == 32   # N = 8, D = 2
    r = c.sensitivity("final_abs_error_N", method="sobol", seed=5).set_index("input")
    y = c.cases.sort_values("case_id")["final_abs_error_N"].to_numpy(float)
    d = sobol.analyze(saltelli_problem(c.spec), y, calc_second_order=False, seed=5)
    for j, name in enumerate(["alpha", "eta_c"]):
        assert r.loc[name, "index"] == d["ST"][j]
        assert r.loc[name, "S1"] == d["S1"][j]
