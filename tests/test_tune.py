"""``sfrj tune`` (issue 23 item 1, docs/tuning.md): gradients through the closed loop, the
derivative-free twins, held-out truth, and the controller files it writes.

One training problem (pi-raw on 8 mc-alpha-eta draws x 200 steps, its two gains) serves the
in-process tests, so the objective's forward program and its two gradient programs compile once:

- the gradient (forward mode) against central finite differences of the same objective: the
  loop is a fixed sequence of smooth operations (a fixed number of warm fixed-point passes per
  step, no adaptive iteration), so the only differences are the finite-difference truncation,
  O(h^2 f''') with h = 1e-4 of the unit box, and round-off of ~1e-16 / h: 1e-5 relative covers
  both with a margin (measured: ~1e-7);
- forward and reverse mode agree to 1e-9 relative (the same derivative, summed in another order);
  the per-case clipping (docs/tuning.md §5) is the exact sum where no case exceeds its cap, and
  shrinks the gradient where some do;
- gradient descent (optax Adam) and CMA-ES reach the same optimum of this 2-parameter problem:
  the same objective within 1 % and the same integral gain within 3 %; the proportional gain
  is weak there (both put it in the small half of its box, where it moves the objective by a
  few per cent);
- ``tune()`` through the campaign engine: the held-out truth is what ``sfrj campaign run`` with
  the written controller file gives on those draws (the same cases, the same numbers);
- controller files: refused when they name code, leave their box, name a field the base does
  not have, or disagree with a spec's params; resume refuses a changed file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import last_json, sfrj

from campaigns import specs as specmod
from campaigns.core.errors import BadInput
from campaigns.model.controllers import read_controller_file
from campaigns.studies import tuner as tune

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"cases": 8, "steps": 200, "convergence.window": 20}


@pytest.fixture(scope="module")
def problem():
    spec = specmod.load("mc-alpha-eta", {**SMALL, "controller": "pi-raw"})
    return tune.Problem(spec, "pi-raw", tune.parameters("pi-raw"), {"iae": 1.0})


def test_gradient_matches_central_differences(problem):
    z = problem.z0
    v, _, g, _ = problem.value_and_grad(z)
    assert problem.mode == "forward"
    h = 1e-4
    for i in range(problem.n_params):
        e = np.zeros(problem.n_params)
        e[i] = h
        fd = (float(problem.value(z + e)[0]) - float(problem.value(z - e)[0])) / (2 * h)
        assert float(g[i]) == pytest.approx(fd, rel=1e-5, abs=1e-9 * abs(float(v)))
    assert np.all(np.abs(np.asarray(g)) > 0)  # both gains move the objective here


def test_reverse_mode_agrees_with_forward(problem):
    z = np.asarray(problem.z0) + 0.05
    _, _, g_fwd, _ = problem.value_and_grad(z)
    problem.mode = "reverse"
    try:
        _, _, g_rev, _ = problem.value_and_grad(z)
    finally:
        problem.mode = "forward"
    np.testing.assert_allclose(np.asarray(g_rev), np.asarray(g_fwd), rtol=1e-9)


def test_per_case_clipping(problem):
    z = problem.z0
    _, _, exact, n0 = problem.value_and_grad(z, 0.0)
    _, _, loose, n_loose = problem.value_and_grad(z, 1e6)      # no case near 1e6 x the median
    assert int(n0) == 0 and int(n_loose) == 0
    np.testing.assert_allclose(np.asarray(loose), np.asarray(exact), rtol=1e-12)
    _, _, tight, n_tight = problem.value_and_grad(z, 1.0)      # at the median: the upper half
    assert 1 <= int(n_tight) <= problem.n_cases
    assert np.linalg.norm(np.asarray(tight)) < np.linalg.norm(np.asarray(exact))


def test_gradient_and_cmaes_reach_the_same_optimum(problem):
    zg, rows_g = tune.run_gradient(problem, 60, lr=0.05, clip=tune.CLIP)
    zc, rows_c = tune.run_cmaes(problem, 60)
    vg, vc = float(problem.value(zg)[0]), float(problem.value(zc)[0])
    v0 = float(problem.value(problem.z0)[0])
    assert max(vg, vc) < 0.6 * v0                       # both improve on the hand tuning a lot
    assert vg == pytest.approx(vc, rel=0.01)
    xg, xc = problem.values(zg), problem.values(zc)
    assert xg["ki"] == pytest.approx(xc["ki"], rel=0.03)
    # kp is weak there: both put it in the small half of its log box (|kp| < 1e-2 mm/N, a
    # sixth of the hand-tuned value), where it moves the objective by a few per cent
    assert zg[0] > 0.5 and zc[0] > 0.5
    assert len(rows_g) == 60 and len(rows_c) == 60
    assert [r["evaluations"] for r in rows_c] == list(range(1, 61))


def test_objective_terms_are_what_they_say(problem):
    v, per = problem.value(problem.z0)
    per = {k: float(x) for k, x in per.items()}
    assert set(per) == {"iae", "band", "limit", "tail"}
    assert float(v) == per["iae"]                        # the weights: iae alone
    assert per["tail"] >= per["iae"]                     # the worst 10 % >= the mean
    assert 0.0 <= per["band"] <= 1.0 and 0.0 <= per["limit"] <= 1.0
    # the smooth IAE is the analysis' iae_rel_s to within the smoothing (d = 1e-4 per step)
    truth = tune.evaluate(problem.spec, "pi-raw")["table"]
    feas = truth["feasible"].to_numpy(bool)
    iae = truth.loc[feas, "iae_rel_s"].mean()
    assert per["iae"] == pytest.approx(iae, abs=1e-4 * SMALL["steps"] * 0.05)


def test_parameters_and_objective_refusals():
    with pytest.raises(BadInput, match="--params"):
        tune.parameters("pi-raw", ["lam"])               # pi-raw reads no forgetting factor
    with pytest.raises(BadInput, match="--bounds kp"):
        tune.parameters("pi-raw", ["kp"], {"kp": (-1.0, 1.0)})   # a log box across zero
    ps = tune.parameters("dmac-incr-lag")
    assert [p.name for p in ps] == ["lam", "R_theta", "R_1", "R_2"]
    lam = ps[0]
    assert lam.from_unit(lam.to_unit(0.995)) == pytest.approx(0.995, rel=1e-14)
    with pytest.raises(BadInput, match="--objective"):
        tune.parse_objective("iae=1,speed=2")
    with pytest.raises(BadInput, match="--objective"):
        tune.parse_objective("iae=1,band=0")              # a zero weight would do nothing
    with pytest.raises(BadInput, match="--bounds"):
        tune.parameters("pi-raw", ["kp"], {"ki": (-1.0, -0.1)})   # a box for a parameter not tuned
    assert tune.parse_objective("iae,tail=0.5") == {"iae": 1.0, "tail": 0.5}


# --- the command line and the controller files ------------------------------------------------

CLI_SMALL = ["--cases", "8", "--set", "steps=200", "--set", "convergence.window=20"]


@pytest.fixture(scope="module")
def tuned(env, tmp_path_factory):
    out = tmp_path_factory.mktemp("tune") / "pi-raw"
    p = sfrj(env, "tune", "mc-alpha-eta", "--controller", "pi-raw", "--out", str(out),
             "--method", "gradient,cmaes,tpe", "--iterations", "4",
             "--objective", "iae=1,tail=0.5", *CLI_SMALL, "--json")
    return out, last_json(p.stdout)


def test_cli_writes_the_files(tuned):
    import pandas as pd

    out, s = tuned
    assert {f.name for f in out.iterdir()} >= {"gradient.toml", "cmaes.toml", "tpe.toml",
                                               "history.parquet", "summary.json", "tune.png"}
    h = pd.read_parquet(out / "history.parquet")
    assert h.groupby("method").size().to_dict() == {"gradient": 4, "cmaes": 4, "tpe": 4}
    assert {"objective", "term_iae", "term_tail", "param_kp", "param_ki", "wall_s"} <= set(h)
    assert s["training"]["seed"] == 0 and s["holdout"]["seed"] == 1
    for method in ("gradient", "cmaes", "tpe"):
        data = read_controller_file(out / f"{method}.toml")
        assert data["base"] == "pi-raw"
        assert data["options"] == pytest.approx(s["methods"][method]["values"], rel=1e-15)
        prov = data["provenance"]
        assert prov["method"] == method and prov["spec_hash"] == s["spec_hash"]
        assert prov["holdout_seed"] == 1


def test_the_file_runs_as_a_controller_with_the_held_out_numbers(env, tuned, tmp_path):
    out, s = tuned
    run = tmp_path / "run"
    p = sfrj(env, "campaign", "run", "mc-alpha-eta", "--controller", str(out / "gradient.toml"),
             "--seed", "1", *CLI_SMALL, "--out", str(run), "--no-progress", "--json")
    got = last_json(p.stdout)
    held = s["methods"]["gradient"]["holdout"]
    assert got["converged"] == held["converged"]
    import pandas as pd

    cases = pd.read_parquet(run / "cases")
    feas = cases["feasible"].to_numpy(bool)
    assert cases.loc[feas, "iae_rel_s"].median() == held["iae_rel_s_median"]  # the same numbers
    m = json.loads((run / "manifest.json").read_text())
    assert m["controller_hash"].startswith("file-sha256:")


def test_a_user_controller_tunes_without_touching_the_package(env, tmp_path):
    """MRAC tuned by CMA-ES; its tuned file runs through ``campaign run`` with the module named
    first (issue 36 item 5: the file's base is the user's own controller, which the file itself
    never imports); an --out holding an earlier run's files is refused without --overwrite,
    and with it none of them stays (issue 36 item 6)."""
    out = tmp_path / "mrac"
    out.mkdir()
    (out / "gradient.toml").write_text("# an earlier run's file\n")
    import os

    e = {k: v for k, v in env.items() if k != "SFRJ_CONTROLLERS"}
    small = ["--cases", "4", "--set", "steps=60", "--set", "convergence.window=10"]
    tune_args = ["tune", "mc-alpha-eta", "--controller", "examples.mrac:MRAC", "--params",
                 "gamma", "--method", "cmaes", "--iterations", "3", *small, "--out", str(out),
                 "--json"]
    old = os.getcwd()
    os.chdir(ROOT)  # examples.mrac is importable from the repository root
    try:
        p = sfrj(e, *tune_args, rc=2)
        line = p.stderr.strip()
        assert "\n" not in line and "--out" in line and "--overwrite" in line, p.stderr
        p = sfrj(e, *tune_args, "--overwrite")
        tuned = out / "cmaes.toml"
        assert sorted(f.name for f in out.iterdir()) == ["cmaes.toml", "history.parquet",
                                                        "summary.json", "tune.png"]
        run = ["campaign", "run", "mc-alpha-eta", *small, "--no-progress", "--json"]
        q = sfrj(e, *run, "--controller", str(tuned), "--out", str(tmp_path / "r0"), rc=2)
        assert f"--controller examples.mrac:MRAC before --controller {tuned}" in q.stderr
        s = last_json(p.stdout)
        q = sfrj(e, *run, "--controller", "examples.mrac:MRAC", "--controller", str(tuned),
                 "--seed", str(s["holdout"]["seed"]), "--out", str(tmp_path / "r1"))
    finally:
        os.chdir(old)
    assert s["controller"] == "examples.mrac:MRAC"
    assert set(s["methods"]["cmaes"]["values"]) == {"gamma"}
    assert 1.0 <= s["methods"]["cmaes"]["values"]["gamma"] <= 200.0
    # the tuned file's campaign on the held-out draws: the tune's held-out truth
    got = last_json(q.stdout)
    assert json.loads((tmp_path / "r1" / "manifest.json").read_text())["spec"]["controller"] \
        == str(tuned)
    held = s["methods"]["cmaes"]["holdout"]
    assert (got["cases"], got["converged"]) == (held["cases"], held["converged"])


def _file(tmp_path, text) -> Path:
    f = tmp_path / "c.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize(("text", "field"), [
    ('format = 1\nbase = "examples.mrac:MRAC"\n', "base"),         # code a file may not name
    ('format = 1\nbase = "pi-raw"\n[options]\nkp = 3.0\n', "options.kp"),       # off its box
    ('format = 1\nbase = "pi-raw"\n[options]\ngain = 1.0\n', "options.gain"),    # not tunable
    ('format = 1\nbase = "pi-raw"\n[params]\nlam = 0.99\n', "params.lam"),       # not read
    ('format = 2\nbase = "pi-raw"\n', "format"),
    ('format = 1\nbase = "pi-raw"\ncode = "x"\n', "code"),
])
def test_bad_controller_files_are_refused(tmp_path, text, field):
    with pytest.raises(BadInput, match=field.replace(".", r"\.")):
        read_controller_file(_file(tmp_path, text))


def test_a_spec_must_agree_with_the_files_params(tmp_path):
    f = _file(tmp_path, 'format = 1\nbase = "dmac-incr-lag"\n[params]\nlam = 0.99\n')
    with pytest.raises(BadInput, match="params.lam"):
        specmod.load("mc-alpha-eta", {"controller": str(f)})
    s = specmod.load("mc-alpha-eta", {"controller": str(f), "params.lam": 0.99})
    assert s["controller"] == str(f)
    from campaigns.cli.campaign import load_controller_flag

    with pytest.raises(BadInput, match="--set params.lam"):
        load_controller_flag(str(f), {"params.lam": 0.98})
    over = {}
    load_controller_flag(str(f), over)
    assert over == {"params.lam": 0.99}


def test_resume_refuses_a_changed_file(tmp_path):
    import campaigns
    from campaigns.results.store import StoreError

    f = _file(tmp_path, 'format = 1\nbase = "pi-raw"\n[options]\nki = -0.1\n')
    out = tmp_path / "run"
    campaigns.run("mc-alpha-eta", out=out, cases=4, steps=60, chunk=2, controller=str(f),
                  convergence={"window": 10}, progress=False)
    f.write_text('format = 1\nbase = "pi-raw"\n[options]\nki = -0.2\n')
    with pytest.raises(StoreError, match="controller file"):
        campaigns.resume(out, progress=False)
