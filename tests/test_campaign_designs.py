"""Study designs (docs/studies.md §2-§3): sobol / lhs / saltelli sampling, [correlation] and
explicit designs; specs without them sample and hash exactly as before."""

import hashlib

import numpy as np
import pandas as pd
import pytest
from conftest import sfrj
from scipy import stats
from scipy.special import ndtri
from scipy.stats import qmc

from campaigns import specs as S
from campaigns.core.errors import BadInput
from campaigns.results.analysis import summarize
from campaigns.sampling import designs as D
from campaigns.sampling.cases import check_draws, draw_param, sample_cases
from campaigns.specs import designs as specs_designs
from campaigns.specs import frozen
from campaigns.specs.fields import random_params, saltelli_problem

#: three laws, one of each kind with a non-trivial ppf (all inside their physical ranges)
LAWS = {
    "params.alpha": {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8},
    "params.eta_c": {"dist": "truncnorm", "mean": 0.75, "std": 0.05, "lo": 0.65, "hi": 0.85},
    "params.altitude_m": {"dist": "uniform", "lo": 23e3, "hi": 36e3},
}
NAMES = ["alpha", "eta_c", "altitude_m"]
CORR = [[1.0, -0.5, 0.3], [-0.5, 1.0, 0.2], [0.3, 0.2, 1.0]]


def _spec(**over):
    return S.load("step", {**LAWS, **over})


def _laws(spec):
    return {n: frozen(spec["params"][n]) for n in NAMES}


# ----------------------------------------------------------------------------- random: unchanged


def test_random_keeps_hashes_and_todays_draws():
    """Specs without the new keys hash as on main before this change (the hashes below were
    computed there) and draw the same numbers; ``sampling = "random"`` given draws bit for bit
    the same (it is recorded, so its hash differs, like every key given)."""
    golden = {"mc-alpha-eta": "67bb9e7d7b84887f78d0f6d9b03b03fdfb8713e2d9b7497e38128a4f2fb48ed7",
              "step": "5afc289f8eebbe230e96fffe98281af35e1121d04bf3d90d5ea030908fd17168",
              "mc-altitude-thrust":
                  "3f90838a684dc1d3f9fbca6f198f2a284a80422cbcffc2ace3cd699e3d13511f"}
    for name, h in golden.items():
        s = S.load(name)
        assert S.spec_hash(s) == h
        assert not {"sampling", "qmc_replicates", "saltelli", "correlation", "design"} & set(s)
    s = S.load("mc-alpha-eta")
    r = S.load("mc-alpha-eta", {"sampling": "random"})
    assert r["sampling"] == "random" and "qmc_replicates" not in r and S.resolve(r) == r
    a, b = sample_cases(s, range(50)), sample_cases(r, range(50))
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    # today's numbers (main before this change, cases 0..2)
    assert a["alpha"][:3].tolist() == [4.7593767374707426e-07, 3.953734693521016e-07,
                                       4.546339520871523e-07]
    assert a["eta_c"][:3].tolist() == [0.5596655703971536, 0.7535772713244732,
                                       0.7621118695458717]


# ----------------------------------------------------------------------------- sobol / lhs


@pytest.mark.parametrize("mode", ["sobol", "lhs"])
def test_qmc_marginals_ks(mode):
    """Each column of a 1024-point design has its law (scipy.stats.kstest against the law's cdf).

    Threshold p > 0.01: for independent draws the test would then fail 1 % of the time by
    chance; a scrambled Sobol' or Latin hypercube design fills [0, 1] far more evenly than
    independent draws (its KS statistic is O(log n / n), not O(1 / sqrt n)), so its p-values sit
    near 1, and the design is a fixed function of the seed: the test is not flaky. A wrong ppf
    (a law mixed up, a column shifted) gives p ~ 0."""
    s = _spec(cases=1024, sampling=mode)
    df = sample_cases(s, range(1024))
    for name, law in _laws(s).items():
        res = stats.kstest(df[name].to_numpy(), law.cdf)
        assert res.pvalue > 0.01, (mode, name, res)
        assert res.statistic < 0.5 * 1.36 / np.sqrt(1024), (mode, name, res)  # well inside iid
    # the unit design is 10 replicates (blocks of consecutive case ids), each through the ppf
    u = D.unit_design(s)
    assert u.shape == (1024, 3) and np.all((u > 0) & (u < 1))
    assert s["qmc_replicates"] == 10 and random_params(s) == NAMES and S.resolve(s) == s
    for j, (name, law) in enumerate(_laws(s).items()):
        # the one quantile map (campaigns.sampling.standard): ppf(u) below 1/2, isf(1 - u) above
        # (1 - u is exact there), the tail rule reliability's standard space uses too
        got = df[name].to_numpy()
        np.testing.assert_array_equal(got, np.where(u[:, j] > 0.5, law.isf(1.0 - u[:, j]),
                                                    law.ppf(u[:, j])))
        # and the law's own ppf to the last bits (the two differ by rounding only)
        np.testing.assert_allclose(got, law.ppf(u[:, j]), rtol=4e-16, atol=0)
    assert df["qmc_replicate"].tolist() == np.repeat(np.arange(10), specs_designs.replicate_sizes(1024, 10)
                                                     ).tolist()
    assert specs_designs.replicate_sizes(1024, 10) == [103] * 4 + [102] * 6


def test_qmc_replicates_are_independent_scramblings():
    """Replicate r is scrambled from (seed, r, DESIGN_STREAM) alone: a Sobol' replicate equals
    scipy's own ``Sobol(scramble=True, rng=...)`` points, and chunks see the same rows."""
    s = _spec(cases=64, sampling="sobol", qmc_replicates=4)
    u = D.unit_design(s)
    for r in range(4):
        rng = np.random.default_rng(np.random.SeedSequence([0, r, D.DESIGN_STREAM]))
        np.testing.assert_array_equal(u[16 * r:16 * (r + 1)],
                                      qmc.Sobol(d=3, scramble=True, rng=rng).random_base2(4))
    whole = sample_cases(s, range(64))
    parts = pd.concat([sample_cases(s, range(i, min(i + 7, 64))) for i in range(0, 64, 7)],
                      ignore_index=True)
    pd.testing.assert_frame_equal(whole, parts, check_exact=True)
    D._design_matrix.cache_clear()          # a fresh process computes the same design
    pd.testing.assert_frame_equal(whole, sample_cases(s, range(64)), check_exact=True)
    other = _spec(cases=64, sampling="sobol", qmc_replicates=4, seed=1)
    assert not np.array_equal(D.unit_design(other), u)


def test_lhs_stratification_and_discrepancy():
    """Latin hypercube: in each replicate every column has exactly one point per stratum
    [k/n, (k+1)/n). Sobol' and LHS designs have a lower (centered L2) discrepancy than
    independent uniform points of the same size (each of 5 iid draws)."""
    s = _spec(cases=1024, sampling="lhs", qmc_replicates=2)
    u = D.unit_design(s)
    for block in (u[:512], u[512:]):
        for j in range(3):
            assert np.array_equal(np.sort(np.floor(block[:, j] * 512).astype(int)),
                                  np.arange(512))
    iid = min(qmc.discrepancy(np.random.default_rng(k).uniform(size=(1024, 3)))
              for k in range(5))
    for mode in ("sobol", "lhs"):
        d = qmc.discrepancy(D.unit_design(_spec(cases=1024, sampling=mode)))
        assert d < iid, (mode, d, iid)


def test_qmc_normal_draws_are_range_checked():
    """A normal law's ppf can leave the physical range: the draw check still refuses it."""
    s = _spec(cases=256, sampling="sobol",
              **{"params.eta_c": {"dist": "normal", "mean": 0.75, "std": 0.3}})
    with pytest.raises(BadInput) as e:
        check_draws(s)
    assert e.value.field == "params.eta_c"


# ----------------------------------------------------------------------------- correlation


def _normal_scores(spec, df):
    return np.column_stack([ndtri(frozen(spec["params"][n]).cdf(df[n].to_numpy()))
                            for n in NAMES])


@pytest.mark.parametrize("mode", ["random", "sobol", "lhs"])
def test_correlation_of_normal_scores_matches_matrix(mode):
    """The normal scores Phi^-1(F(x)) of the correlated columns have the matrix's correlation,
    within 3 / sqrt(n): the standard error of a sample correlation is (1 - rho^2) / sqrt(n) <=
    1 / sqrt(n), so 3 / sqrt(n) is a 3-sigma band (n = 2000: 0.067). Marginals keep their law
    (KS, threshold as in test_qmc_marginals_ks) and the uncorrelated parameters keep their
    draws."""
    n = 2000
    corr = {"correlation": {"params": NAMES, "matrix": CORR},
            "params.lam": {"dist": "uniform", "lo": 0.99, "hi": 0.999}}
    s = _spec(cases=n, sampling=mode, **corr)
    assert S.resolve(s) == s and s["correlation"] == {"params": NAMES, "matrix": CORR}
    df = sample_cases(s, range(n))
    r = np.corrcoef(_normal_scores(s, df), rowvar=False)
    assert np.max(np.abs(r - np.array(CORR))) < 3 / np.sqrt(n), r
    for name, law in _laws(s).items():
        assert stats.kstest(df[name].to_numpy(), law.cdf).pvalue > 0.01
    plain = _spec(cases=n, sampling=mode, **{"params.lam": corr["params.lam"]})
    if mode == "random":     # lam is not correlated: today's stream draws, bit for bit
        np.testing.assert_array_equal(df["lam"], draw_param(plain, "lam", range(n)))


def test_correlation_identity_is_todays_normal_draws():
    """Random sampling with an identity matrix: a normal law's value is
    ppf(Phi(z)) of the first standard normal z of its case stream, i.e. today's draw
    mean + std z, up to the round trip Phi -> Phi^-1 (relative 1e-9: |z| < 5 here, where that
    round trip loses at most ~eps / phi(5) ~ 1e-10 in z)."""
    base = S.load("mc-alpha-eta", {"cases": 500})
    s = S.load("mc-alpha-eta", {"cases": 500, "correlation": {
        "params": ["alpha", "eta_c"], "matrix": [[1.0, 0.0], [0.0, 1.0]]}})
    for name in ("alpha", "eta_c"):
        np.testing.assert_allclose(draw_param(s, name, range(500)),
                                   draw_param(base, name, range(500)), rtol=1e-9)


# ----------------------------------------------------------------------------- saltelli


def test_saltelli_rows_are_salibs_sample_through_ppf():
    """Row i = case id i = row i of SALib's own sample (seeded from (seed, SALTELLI_STREAM)),
    each column through its law's ppf; the recorded problem is the shared helper's."""
    from SALib.sample import sobol as salib_sobol

    n_base = 64
    s = _spec(cases=n_base * 5, sampling="saltelli", seed=3)
    problem = saltelli_problem(s)
    assert problem == {"num_vars": 3, "names": NAMES, "bounds": [[0.0, 1.0]] * 3}
    assert s["saltelli"] == {"N": n_base, "names": NAMES, "calc_second_order": False}
    assert S.resolve(s) == s
    rng = np.random.default_rng(np.random.SeedSequence([3, D.SALTELLI_STREAM]))
    x = salib_sobol.sample(problem, n_base, calc_second_order=False, scramble=True, seed=rng)
    df = sample_cases(s, range(s["cases"]))
    for j, (name, law) in enumerate(_laws(s).items()):
        got = df[name].to_numpy()
        np.testing.assert_array_equal(got, np.where(x[:, j] > 0.5, law.isf(1.0 - x[:, j]),
                                                    law.ppf(x[:, j])))
        np.testing.assert_allclose(got, law.ppf(x[:, j]), rtol=4e-16, atol=0)
    assert "qmc_replicate" not in df


def test_saltelli_design_recovers_known_indices():
    """SALib's analysis on the design (case table sorted by case_id) finds the Sobol' indices of
    Y = u_alpha + 2 u_eta + 0 u_alt (u = F(x), uniform): S1 = ST = [1/5, 4/5, 0]. Tolerance 0.05:
    about SALib's own bootstrap 95 % half-widths at N = 1024 for this model (0.02-0.07); the
    estimates land within 1e-3 (a fixed design of the seed: not flaky)."""
    from SALib.analyze import sobol as salib_analyze

    s = _spec(cases=1024 * 5, sampling="saltelli")
    df = sample_cases(s, range(s["cases"]))
    u = {n: frozen(s["params"][n]).cdf(df[n].to_numpy()) for n in NAMES}
    y = u["alpha"] + 2.0 * u["eta_c"]
    res = salib_analyze.analyze(saltelli_problem(s), y, calc_second_order=False, seed=1)
    np.testing.assert_allclose(res["S1"], [0.2, 0.8, 0.0], atol=0.05)
    np.testing.assert_allclose(res["ST"], [0.2, 0.8, 0.0], atol=0.05)


# ----------------------------------------------------------------------------- intervals


def test_qmc_summary_interval_is_student_t_over_replicates():
    """Under sobol / lhs the summary's interval is the t interval over the replicate rates (slow
    twin: the formula mean -/+ t_{R-1, 0.975} s / sqrt(R) by hand), and says so; Wilson where the
    replicates agree and for random sampling."""
    from campaigns.cli.results import print_summary
    from campaigns.results.analysis import wilson

    reps = np.repeat(np.arange(4), 5)
    conv = np.array([1, 1, 1, 1, 0, 1, 1, 1, 0, 0, 1, 1, 1, 1, 1, 1, 1, 0, 1, 1], bool)
    cases = pd.DataFrame({"case_id": np.arange(20), "qmc_replicate": reps, "converged": conv,
                          "feasible": True, "status": np.where(conv, "converged",
                                                              "not_converged"),
                          "settle_step": 0})
    out = summarize(cases, "x")
    rates = np.array([0.8, 0.6, 1.0, 0.8])
    half = stats.t.ppf(0.975, 3) * rates.std(ddof=1) / 2.0
    assert out["interval"] == "qmc-replicates (R=4, Student t)"
    np.testing.assert_allclose(out["ci95"], [rates.mean() - half, min(1.0, rates.mean() + half)],
                               rtol=1e-12)
    assert out["interval_feasible"] == out["interval"] and out["ci95_feasible"] == out["ci95"]
    import io

    text = io.StringIO()
    print_summary(out, text)
    assert "95 % qmc-replicates (R=4, Student t) [" in text.getvalue()
    agree = summarize(cases.assign(converged=True, status="converged"), "x")
    assert agree["interval"] == "wilson (the 4 qmc replicates agree)"
    assert agree["ci95"] == list(wilson(20, 20))
    plain = summarize(cases.drop(columns="qmc_replicate"), "x")
    assert plain["interval"] == "wilson" and plain["ci95"] == list(wilson(16, 20))
    text = io.StringIO()
    print_summary(plain, text)
    assert "(95 % Wilson [" in text.getvalue()


# ----------------------------------------------------------------------------- explicit designs


def _write_design(path, df):
    if str(path).endswith(".csv"):
        df.to_csv(path, index=False)
    else:
        df.to_parquet(path)
    return hashlib.sha256(path.read_bytes()).hexdigest()


ROWS = pd.DataFrame({"alpha": [4.0e-7, 4.4e-7, 4.8e-7, 5.2e-7],
                     "eta_c": [0.70, 0.75, 0.80, 0.72],
                     "altitude_m": [25e3, 30e3, 33e3, 28e3]})


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_explicit_design_resolves_and_replaces_draws(tmp_path, suffix):
    """Columns replace their parameters' draws (row i = case i); the others are drawn as usual;
    the resolved spec holds the file's absolute path, sha256 and columns; cases = its rows."""
    f = tmp_path / f"inputs{suffix}"
    sha = _write_design(f, ROWS[["alpha", "eta_c"]])
    toml = tmp_path / "sub" / "spec.toml"
    toml.parent.mkdir()
    toml.write_text(f'design = "../inputs{suffix}"\n[params.lam]\ndist = "uniform"\n'
                    'lo = 0.99\nhi = 0.999\n')
    s = S.load(toml)
    assert s["design"] == {"path": str(f.resolve()), "sha256": sha,
                           "columns": ["alpha", "eta_c"]}
    assert s["cases"] == 4 and S.resolve(s) == s
    df = sample_cases(s, range(4))
    assert df["alpha"].tolist() == ROWS["alpha"].tolist()
    assert df["eta_c"].tolist() == ROWS["eta_c"].tolist()
    lam = S.load("step", {"cases": 4, "params.lam": {"dist": "uniform", "lo": 0.99,
                                                      "hi": 0.999}})
    np.testing.assert_array_equal(df["lam"], draw_param(lam, "lam", range(4)))


def test_explicit_design_runs_as_given(tmp_path, monkeypatch):
    """End to end (4 cases, 60 steps, no histories): the case table holds the design's values;
    a changed file is another spec (resume refuses it). Then a tiny sobol campaign: its case
    table carries each case's replicate and its summary names the interval."""
    import campaigns
    import campaigns.api
    from campaigns.results.store import StoreError

    f = tmp_path / "inputs.csv"
    _write_design(f, ROWS)
    toml = tmp_path / "explicit.toml"
    toml.write_text('design = "inputs.csv"\nsteps = 60\nhistories = "none"\n'
                    '[convergence]\nwindow = 10\n')
    monkeypatch.chdir(tmp_path.parent)           # relative to the spec file, not the cwd
    out = tmp_path / "out"
    c = campaigns.run(str(toml), out=out, progress=False)
    assert c.complete and c.cases["case_id"].tolist() == [0, 1, 2, 3]
    for col in ROWS:
        assert c.cases[col].tolist() == ROWS[col].tolist()
    assert c.summary()["interval"] == "wilson"
    _write_design(f, ROWS.assign(alpha=ROWS["alpha"] * 1.01))
    with pytest.raises(StoreError, match="design.sha256"):
        campaigns.api.resume(out, progress=False)

    q = campaigns.run("step", out=tmp_path / "sobol", progress=False, cases=4, steps=60,
                      histories="none", sampling="sobol", qmc_replicates=2,
                      convergence={"window": 10}, params=dict(
                          alpha=LAWS["params.alpha"], eta_c=LAWS["params.eta_c"]))
    assert q.cases["qmc_replicate"].tolist() == [0, 0, 1, 1]
    s = q.spec
    np.testing.assert_array_equal(q.cases["alpha"], D.design_matrix(s)[:, 0])
    assert q.summary()["interval"].startswith(("qmc-replicates (R=2", "wilson (the 2 qmc"))


# ----------------------------------------------------------------------------- bad input


def _bad_design(tmp_path, df=None, name="inputs.csv", text=None):
    f = tmp_path / name
    if text is not None:
        f.write_text(text)
    elif df is not None:
        _write_design(f, df)
    return str(f)


@pytest.mark.parametrize("over, field", [
    ({"sampling": "grid"}, "sampling"),
    ({"sampling": 1}, "sampling"),
    ({"sampling": "sobol", "qmc_replicates": 1}, "qmc_replicates"),
    ({"sampling": "sobol", "cases": 4, "qmc_replicates": 5}, "qmc_replicates"),
    ({"qmc_replicates": 4}, "qmc_replicates"),
    ({"sampling": "saltelli", "qmc_replicates": 4, "cases": 160}, "qmc_replicates"),
    ({"sampling": "lhs", "params.altitude_m.group": 5}, "params.altitude_m.group"),
    ({"sampling": "saltelli", "cases": 100}, "cases"),
    ({"sampling": "saltelli", "cases": 5}, "cases"),               # N = 1
    ({"sampling": "saltelli", "cases": 160, "saltelli": {"N": 3}}, "saltelli"),
    ({"saltelli": {"N": 32}}, "saltelli"),
    ({"sampling": "saltelli", "cases": 160, "sweep.lam": [0.99, 1.0]}, "sweep"),
    ({"sampling": "saltelli", "cases": 160,
      "correlation": {"params": NAMES, "matrix": CORR}}, "correlation"),
    ({"correlation": {"params": ["alpha", "lam"], "matrix": [[1, 0], [0, 1]]}},
     "correlation.params[1]"),
    ({"correlation": {"params": ["alpha"], "matrix": [[1]]}}, "correlation.params"),
    ({"correlation": {"params": ["alpha", "alpha"], "matrix": [[1, 0], [0, 1]]}},
     "correlation.params[1]"),
    ({"correlation": {"params": ["alpha", "eta_c"], "matrix": [[1, 0.5], [0.4, 1]]}},
     "correlation.matrix[0][1]"),
    ({"correlation": {"params": ["alpha", "eta_c"], "matrix": [[1, 0.5], [0.5, 2]]}},
     "correlation.matrix[1][1]"),
    ({"correlation": {"params": ["alpha", "eta_c"], "matrix": [[1, 0.5]]}},
     "correlation.matrix"),
    ({"correlation": {"params": NAMES,
                      "matrix": [[1, 0.9, -0.9], [0.9, 1, 0.9], [-0.9, 0.9, 1]]}},
     "correlation.matrix"),
    ({"correlation": {"params": ["alpha", "eta_c"]}}, "correlation.matrix"),
    ({"correlation": {"params": ["alpha", "eta_c"], "matrix": [[1, 0], [0, 1]], "rho": 1}},
     "correlation.rho"),
    ({"correlation": {"params": ["alpha", "altitude_m"], "matrix": [[1, 0], [0, 1]],
                      }, "params.altitude_m.group": 5}, "params.altitude_m.group"),
])
def test_bad_design_keys(over, field):
    with pytest.raises(BadInput) as e:
        _spec(**over)
    assert e.value.field == field, e.value


def test_design_keys_are_one_list():
    from campaigns import sampling

    assert sampling.cases.SPEC_KEYS is specs_designs.SPEC_KEYS


def test_bad_sampling_without_random_params():
    with pytest.raises(BadInput) as e:
        S.load("step", {"sampling": "sobol"})
    assert e.value.field == "sampling"


def test_bad_explicit_designs(tmp_path):
    cases = [
        (dict(df=ROWS.assign(bogus=1.0)), "design.bogus"),
        (dict(df=ROWS.assign(beta=0.1)), "design.beta"),         # an effect that is off
        (dict(df=ROWS.assign(eta_c=[0.7, 0.8, 1.2, 0.7])), "design.eta_c"),
        (dict(df=ROWS.assign(alpha=[4e-7, np.nan, 4e-7, 4e-7])), "design.alpha"),
        (dict(df=ROWS.assign(alpha="x")), "design.alpha"),
        (dict(text="not, a\n\"design"), "design"),
        (dict(text=""), "design"),
        (dict(name="inputs.parquet", text="garbage"), "design"),
        (dict(name="inputs.xlsx", text="garbage"), "design"),
        (dict(name="missing.csv"), "design"),
    ]
    for kw, field in cases:
        path = _bad_design(tmp_path, **kw)
        with pytest.raises(BadInput) as e:
            S.resolve({"design": path})
        assert e.value.field == field, (kw, e.value)
    with pytest.raises(BadInput) as e:
        S.resolve({"design": 3})
    assert e.value.field == "design"
    good = _bad_design(tmp_path, df=ROWS, name="good.csv")
    for over, field in (({"cases": 5}, "cases"), ({"sweep.lam": [0.9, 1.0]}, None),
                        ({"sampling": "saltelli"}, "design")):
        if field is None:
            assert S.resolve({"design": good}, over)["cases"] == 4
            continue
        with pytest.raises(BadInput) as e:
            S.resolve({"design": good}, over)
        assert e.value.field == field
    swept = _bad_design(tmp_path, df=ROWS.assign(lam=0.99), name="swept.csv")
    with pytest.raises(BadInput) as e:
        S.resolve({"design": swept}, {"sweep.lam": [0.9, 1.0]})
    assert e.value.field == "design.lam"
    s = S.resolve({"design": good})
    with pytest.raises(BadInput) as e:
        S.resolve({**s, "design": {**s["design"], "sha256": "0" * 64}})
    assert e.value.field == "design.sha256"
    with pytest.raises(BadInput, match="row 2"):     # the row of an out-of-range value
        S.resolve({"design": _bad_design(tmp_path, df=ROWS.assign(eta_c=[0.7, 0.8, 1.2,
                                                                               0.7]))})


def test_bad_inputs_exit_2_on_the_cli(env, tmp_path):
    """``sfrj campaign run SPEC.toml --out DIR``: exit 2, one line naming the field."""
    specs = {
        "correlation.matrix": '[params.alpha]\ndist = "normal"\nmean = 4.44e-7\nstd = 4.44e-8\n'
                              '[params.eta_c]\ndist = "normal"\nmean = 0.75\nstd = 0.05\n'
                              '[params.altitude_m]\ndist = "uniform"\nlo = 23e3\nhi = 36e3\n'
                              '[correlation]\nparams = ["alpha", "eta_c", "altitude_m"]\n'
                              'matrix = [[1, 0.9, -0.9], [0.9, 1, 0.9], [-0.9, 0.9, 1]]\n',
        "cases": 'sampling = "saltelli"\ncases = 100\n[params.alpha]\ndist = "normal"\n'
                 'mean = 4.44e-7\nstd = 4.44e-8\n',
        "design": 'design = "nowhere.parquet"\n',
    }
    for i, (field, text) in enumerate(specs.items()):
        f = tmp_path / f"bad{i}.toml"
        f.write_text(text)
        p = sfrj(env, "campaign", "run", str(f), "--out", str(tmp_path / f"out{i}"), rc=2)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and f"invalid {field}=" in lines[0], p.stderr
        assert not (tmp_path / f"out{i}").exists()
        if field == "cases":           # the allowed nearby sizes N * (D + 2), D = 1
            assert "nearby: 48, 96, 192, 384" in lines[0]
