"""End to end with the real engine: chunking, backends, kill + resume, refusals, figures.

Every engine run happens in a ``sfrj`` subprocess (as a user runs it). They share the session's
persistent JAX compilation cache (tests/conftest.py ``env``), so the batch shape (7 cases x 60
steps) compiles once; results are bitwise the same with or without it. The pytest process itself
only reads the results.
"""

import json
import os

import matplotlib.image as mpimg
import numpy as np
import pytest
from conftest import KILL, assert_same_results, last_json, sfrj

from campaigns.api import load
from campaigns.cli import main

N = 28
BASE = ["mc-alpha-eta", "--cases", str(N), "--set", "steps=60", "--no-progress"]


@pytest.fixture(scope="module")
def ref(env, tmp_path_factory):
    """The reference: chunks of 7 cases, in-process backend."""
    out = tmp_path_factory.mktemp("runs") / "ref"
    p = sfrj(env, "campaign", "run", *BASE, "--chunk", "7", "--out", str(out), "--json")
    s = last_json(p.stdout)
    assert s["cases"] == N and s["complete"] is True and s["out"] == str(out)
    return out


def test_reference_layout_and_manifest(ref):
    m = json.loads((ref / "manifest.json").read_text())
    assert m["campaign"] == "mc-alpha-eta" and m["complete"] is True
    assert m["chunks_done"] == [0, 1, 2, 3] and m["n_chunks"] == 4
    assert m["spec"]["steps"] == 60 and m["spec"]["cases"] == N and len(m["spec_hash"]) == 64
    assert m["versions"]["jax"] and "convergence" in m and m["created"] and m["updated"]
    assert m["table_hash"] and m["runs"][0]["backend"] == "local" and m["runs"][0]["finished"]
    assert sorted(p.name for p in (ref / "cases").iterdir()) == [
        f"chunk-{i:05d}.parquet" for i in range(4)]
    assert len(list((ref / "histories").iterdir())) == 4
    c = load(ref)
    cases = c.cases
    assert cases["case_id"].tolist() == list(range(N))
    for col in ("case_id", "seed", "converged", "status", "feasible", "alpha", "eta_c",
                "altitude_m", "commands_N", "settle_step", "final_abs_error_N",
                "max_abs_error_late_N", "controller", "thrust_min_N", "thrust_max_N",
                "table_clamped_steps"):
        assert col in cases, col
    assert set(cases["status"]) <= {"converged", "not_converged", "nonfinite", "burnout"}
    h = c.histories([0, 5])
    assert sorted(set(h["case_id"])) == [0, 5] and len(h) == 120
    for col in ("case_id", "k", "t_s", "command_N", "thrust_N", "u", "r_0_m", "r_3_m",
                "p_t4_Pa", "X_CO", "phi_G", "gain_accepted", "z", "K_0", "Theta_0_0"):
        assert col in h, col
    # the analysis agrees with the stored history
    row = cases.iloc[5]
    h5 = h[h["case_id"] == 5]
    err = np.abs(h5["thrust_N"].to_numpy() - h5["command_N"].to_numpy())
    assert row["final_abs_error_N"] == pytest.approx(err[-1])
    assert row["max_abs_error_late_N"] == pytest.approx(err[-50:].max())
    assert row["converged"] == bool(np.all(err[-50:] <= 0.01 * h5["command_N"].to_numpy()[-50:]))


def test_single_chunk_gives_the_same_cases(ref, env, tmp_path):
    out = tmp_path / "one"
    sfrj(env, "campaign", "run", *BASE, "--chunk", str(N), "--out", str(out))
    assert len(list((out / "cases").iterdir())) == 1
    assert_same_results(ref, out)


def test_dask_local_cluster_gives_the_same_cases(ref, env, tmp_path):
    out = tmp_path / "dask"
    sfrj(env, "campaign", "run", *BASE, "--chunk", "7", "--backend", "dask", "--jobs", "2",
         "--out", str(out))
    assert_same_results(ref, out)


def test_dask_scheduler_address(ref, env, tmp_path):
    from distributed import LocalCluster

    jax_env = {k: v for k, v in env.items() if k.startswith("JAX_")}
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, env=jax_env) as cluster:
        out = tmp_path / "sched"
        sfrj(env, "campaign", "run", *BASE, "--chunk", "7", "--scheduler",
             cluster.scheduler_address, "--out", str(out))
    assert json.loads((out / "manifest.json").read_text())["runs"][-1]["backend"] == "dask"
    assert_same_results(ref, out)


def test_sigkill_then_resume_on_joblib_holds_every_case_once(ref, env, tmp_path):
    """SIGKILLed (local backend) at the start of its second chunk, through the documented hook
    ``SFRJ_FAULT_KILL_CHUNK=1`` (campaigns/execution/runner.py: the process computing chunk 1 kills
    itself, so the kill lands at the same point on a loaded machine too), then its one written
    chunk torn: the resume on the joblib backend (2 loky processes) reruns every chunk, so this
    is also the joblib run compared with the reference."""
    out = tmp_path / "killed"
    sfrj(env, "campaign", "run", *BASE, "--chunk", "7", "--out", str(out), rc=-9,
         extra_env={KILL: "1"})
    # killed after chunk 0 was written and recorded, before anything of chunk 1
    m = json.loads((out / "manifest.json").read_text())
    assert m["chunks_done"] == [0] and m["complete"] is False
    assert [r["backend"] for r in m["runs"]] == ["local"] and "finished" not in m["runs"][0]
    first = out / "cases" / "chunk-00000.parquet"
    assert [p.name for p in (out / "cases").glob("chunk-*.parquet")] == [first.name]
    assert not list(out.rglob(".tmp-*"))
    # a torn chunk file (as after a crash of a non-atomic writer) is detected and rerun
    first.write_bytes(first.read_bytes()[:100])
    p = sfrj(env, "campaign", "resume", str(out), "--backend", "joblib", "--jobs", "2", "--json")
    assert "chunk 00000" in p.stderr and "rerunning" in p.stderr
    s = last_json(p.stdout)
    assert s["cases"] == N and s["complete"] is True
    c = load(out)
    assert c.cases["case_id"].tolist() == list(range(N))          # each case exactly once
    h = c.histories(columns=["case_id", "k"])
    assert not h.duplicated().any() and len(h) == N * 60
    assert_same_results(ref, out)
    m = json.loads((out / "manifest.json").read_text())
    assert [r["backend"] for r in m["runs"]] == ["local", "joblib"]
    assert m["runs"][1]["chunks_missing"] == 4 and m["runs"][1]["finished"]


def test_run_into_existing_dir_continues_or_refuses(ref, env, tmp_path, capsys):
    # same spec: nothing missing, nothing rerun, exit 0
    before = {p.name: p.stat().st_mtime_ns for p in (ref / "cases").iterdir()}
    assert main(["campaign", "run", *BASE, "--chunk", "7", "--out", str(ref)]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (ref / "cases").iterdir()} == before
    # another spec into the same dir: refused, exit 2, one line
    rc = main(["campaign", "run", *BASE, "--chunk", "7", "--out", str(ref), "--seed", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "another spec" in err and "seed" in err
    assert len(err.strip().splitlines()) == 1


def test_resume_refuses_changed_spec_or_table(ref, tmp_path, capsys):
    import shutil

    for what in ("spec", "table"):
        d = tmp_path / what
        shutil.copytree(ref, d)
        m = json.loads((d / "manifest.json").read_text())
        if what == "spec":
            m["spec"]["convergence"]["tol"] = 0.02        # hash no longer matches
        else:
            m["table_hash"] = "0" * 64
        (d / "manifest.json").write_text(json.dumps(m))
        (d / "cases" / "chunk-00003.parquet").unlink()     # something to resume
        rc = main(["campaign", "resume", str(d), "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert ("spec changed" in err) if what == "spec" else ("another equilibrium table" in err)
        assert not (d / "cases" / "chunk-00003.parquet").exists()
    rc = main(["campaign", "resume", str(tmp_path / "nothing-here")])
    assert rc == 2 and "no manifest" in capsys.readouterr().err


def test_results_cli(ref, capsys):
    assert main(["results", "summary", str(ref), "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    for key in ("campaign", "cases", "converged", "rate", "ci95", "feasible_cases",
                "rate_feasible", "settle_step_median"):
        assert key in s
    cases = load(ref).cases
    assert s["converged"] == int(cases["converged"].sum()) and len(s["ci95"]) == 2
    assert main(["results", "summary", str(ref), "--min-rate", "1.0"]) == (
        0 if s["rate"] == 1.0 else 1)
    capsys.readouterr()
    assert main(["results", "query", str(ref), "--where", "status = 'converged'",
                 "--columns", "case_id,status,settle_step", "--format", "csv"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "case_id,status,settle_step" and len(lines) == 1 + s["converged"]
    assert main(["results", "query", str(ref), "--where", "eta_c > 0.75", "--json"]) == 0
    q = last_json(capsys.readouterr().out)
    assert q["count"] == int((cases["eta_c"] > 0.75).sum())
    assert main(["results", "sql", str(ref),
                 "SELECT count(*) AS n FROM histories WHERE k = 59", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip())["rows"] == [{"n": N}]
    for argv in (["results", "query", str(ref), "--columns", "nope"],
                 ["results", "query", str(ref), "--where", "nope >"],
                 ["results", "sql", str(ref), "SELECT * FROM nope"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "allowed" in err
    assert load(ref).sql("SELECT count(*) AS n FROM cases")["n"].iloc[0] == N


def test_plot_mc(ref, tmp_path, capsys):
    out = tmp_path / "mc.png"
    assert main(["plot", str(ref), "--out", str(out), "--json"]) == 0
    r = last_json(capsys.readouterr().out)
    assert r["kinds"] == ["scatter", "histories"]
    assert [os.path.basename(f) for f in r["figures"]] == ["mc.png", "mc-histories.png"]
    assert main(["plot", str(ref), "--kind", "history", "--case", "3",
                 "--out", str(tmp_path / "h.png")]) == 0
    # PNGs of each figure's size at 120 dpi (tests/test_campaign_figures.py checks their content)
    for f, shape in (("mc.png", (600, 840)), ("mc-histories.png", (540, 960)),
                     ("h.png", (1080, 840))):
        assert (tmp_path / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        im = mpimg.imread(tmp_path / f)
        assert im.shape[:2] == shape and (im[..., :3] < 0.5).any(), f   # sized, not blank


def test_altitude_campaign_commands_in_the_reachable_range(env, tmp_path):
    # a one-at-a-time sweep rides along: its columns must survive the engine
    alt = tmp_path / "alt"
    sfrj(env, "campaign", "run", "mc-altitude-staircase", "--cases", "7", "--chunk", "7",
         "--set", "steps=60", "--set", "convergence.window=10", "--no-progress",
         "--set", "sweep={lam=[0.99, 1.0]}", "--out", str(alt))
    cases = load(alt).cases
    assert cases["varied"].tolist() == ["lam"] * 7
    assert cases["lam"].tolist() == [0.99, 1.0] * 3 + [0.99]
    assert cases["segment_steps"].map(list).tolist() == [[12] * 5] * 7
    assert ((cases["altitude_m"] >= 23e3) & (cases["altitude_m"] <= 36e3)).all()
    assert all(len(c) == 5 for c in cases["commands_N"])
    assert cases["segment_converged"].map(len).tolist() == [5] * 7
    # commands inside the reachable range at nominal alpha/eta_c, less the margins: feasible
    assert cases["feasible"].all()
    for kind in ("scatter", "histories", "sensitivity"):
        assert main(["plot", str(alt), "--kind", kind, "--out", str(tmp_path / "a.png")]) == 0
