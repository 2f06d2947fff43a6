"""Adaptive stopping (docs/studies.md §5): the ``[stopping]`` spec table, the rule, the runner's
stop (local, joblib, interrupted and resumed), completeness as status / summary / resume see it,
and the convergence plot.

The campaigns are tiny (mc-alpha-eta, 60 steps, chunks of 4, cap 48, histories none) with a tight
band (``convergence.tol = 0.001``, i.e. 0.1 N at 100 N) so that about two thirds of the cases
converge and the rule has something to decide.
"""

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from conftest import KILL, cli, last_json, main_rc, sfrj
from scipy.stats import binomtest

from campaigns.api import load
from campaigns.results.analysis import wilson
from campaigns.results.stopping import Stopper, complete, rule_at

BASE = ["campaign", "run", "mc-alpha-eta", "--cases", "48", "--chunk", "4", "--histories", "none",
        "--set", "steps=60", "--set", "convergence.window=20", "--set", "convergence.tol=0.001",
        "--no-progress", "--json"]
#: stops at 28 cases (7 of 12 chunks) for seed 0: checked independently below
HALF_WIDTH = 0.175
RULE = ["--set", f"stopping.half_width={HALF_WIDTH}", "--set", "stopping.min_cases=8"]


def scipy_wilson(k: int, n: int) -> tuple[float, float]:
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return ci.low, ci.high


def test_wilson_matches_scipy():
    """campaigns.results.analysis.wilson against scipy.stats.binomtest(...).proportion_ci(method=
    "wilson") for every k of small n and spread k of large n; tolerance 1e-12 absolute (both
    are the closed form in float64: they differ by rounding only, ~1e-16)."""
    pairs = [(k, n) for n in range(1, 81) for k in range(n + 1)]
    pairs += [(k, n) for n in (100, 999, 1000, 1537, 12345, 100000)
              for k in (0, 1, 2, n // 10, n // 3, n // 2, n - 2, n - 1, n)]
    for k, n in pairs:
        lo, hi = wilson(k, n)
        slo, shi = scipy_wilson(k, n)
        assert abs(lo - slo) <= 1e-12 and abs(hi - shi) <= 1e-12, (k, n, lo, hi, slo, shi)


def _first_stop(conv: np.ndarray, chunk: int, rule: dict) -> tuple[int, str]:
    """The independent recomputation: the first chunk boundary whose prefix satisfies the rule
    (scipy's Wilson intervals), else the cap."""
    n_all = conv.size
    for n in list(range(chunk, n_all, chunk)) + [n_all]:
        if n < rule.get("min_cases", 100):
            continue
        k = int(conv[:n].sum())
        lo, hi = scipy_wilson(k, n)
        if "half_width" in rule and (hi - lo) / 2 <= rule["half_width"]:
            return n, "half_width"
        if "max_fail_rate" in rule:
            flo, fhi = scipy_wilson(n - k, n)
            if flo > rule["max_fail_rate"] or fhi < rule["max_fail_rate"]:
                return n, "max_fail_rate"
    return n_all, "cap"


def test_rule_at_matches_an_independent_check():
    """rule_at over every (k, n) up to 60 and three rules agrees with the scipy recomputation
    (up to intervals within 1e-12 of the thresholds, where rounding may decide)."""
    rules = [{"half_width": 0.1, "min_cases": 10}, {"max_fail_rate": 0.05, "min_cases": 10},
             {"half_width": 0.08, "max_fail_rate": 0.3, "min_cases": 1}]
    for rule in rules:
        for n in range(1, 61):
            for k in range(n + 1):
                got = rule_at(rule, n, k)
                conv = np.array([True] * k + [False] * (n - k))
                n_stop, reason = _first_stop(conv, n, rule)     # one boundary: n itself
                want = reason if reason != "cap" else None
                lo, hi = scipy_wilson(k, n)
                near = abs((hi - lo) / 2 - rule.get("half_width", -1)) < 1e-12 or any(
                    abs(x - rule.get("max_fail_rate", -1)) < 1e-12 for x in (1 - hi, 1 - lo))
                if not near:
                    assert (got or {}).get("reason") == want, (rule, n, k, got)
                if got is not None:
                    assert got["cases"] == n and got["converged"] == k
    assert rule_at(rules[0], 8, 8, last=True)["reason"] == "cap"   # min_cases not reached


@pytest.mark.parametrize("setting, field", [
    ("stopping.half_width=0", "stopping.half_width"),
    ("stopping.half_width=0.6", "stopping.half_width"),
    ("stopping.half_width='wide'", "stopping.half_width"),
    ("stopping.max_fail_rate=1.0", "stopping.max_fail_rate"),
    ("stopping.max_fail_rate=-0.1", "stopping.max_fail_rate"),
    ("stopping.min_cases=0", "stopping.min_cases"),
    ("stopping.min_cases=2.5", "stopping.min_cases"),
    ("stopping.every=0", "stopping.every"),
    ("stopping.often=3", "stopping.often"),
    ("stopping.min_cases=5", "stopping"),            # neither half_width nor max_fail_rate
    ("stopping=3", "stopping"),
])
def test_bad_stopping_values_exit_2(setting, field, capsys, tmp_path):
    rc = main_rc(["campaign", "run", "step", "--out", str(tmp_path / "x"), "--set", setting])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"invalid {field}=" in err[0], err
    assert not (tmp_path / "x").exists()


def test_spec_records_stopping_only_where_given():
    from campaigns import specs as S

    plain = S.load("mc-alpha-eta")
    assert "stopping" not in plain
    s = S.load("mc-alpha-eta", {"stopping.max_fail_rate": 0.05})
    assert s["stopping"] == {"max_fail_rate": 0.05, "min_cases": 100, "every": 50}
    assert S.resolve(s) == s and S.spec_hash(s) != S.spec_hash(plain)


# ----------------------------------------------------------------------------- campaigns


@pytest.fixture(scope="module")
def runs(env, tmp_path_factory):
    """The stopping campaign (local), the same with a rule that never holds (the cap), and
    the stopping campaign on joblib with 2 workers."""
    root = tmp_path_factory.mktemp("stopping")
    out = {"stop": root / "stop", "cap": root / "cap", "joblib": root / "joblib"}
    out["stop_json"] = last_json(sfrj(env, *BASE, *RULE, "--out", str(out["stop"])).stdout)
    out["cap_json"] = last_json(sfrj(env, *BASE, "--set", "stopping.half_width=0.001",
                                     "--set", "stopping.min_cases=8",
                                     "--out", str(out["cap"])).stdout)
    sfrj(env, *BASE, *RULE, "--out", str(out["joblib"]), "--backend", "joblib", "--jobs", "2")
    return out


def _files(d):
    return {p.name: p.read_bytes() for p in sorted((d / "cases").iterdir())}


def test_stops_where_an_independent_recomputation_says(runs):
    """The stop point is the first chunk boundary whose prefix satisfies the rule: recomputed
    with scipy from the case table of the cap run (every case, the same case results: a case
    depends on (seed, case id) only), and from the stopped run's own table."""
    stop, cap = load(runs["stop"]), load(runs["cap"])
    full = cap.cases["converged"].to_numpy(bool)
    assert cap.spec["cases"] == len(full) == 48
    n, reason = _first_stop(full, 4, {"half_width": HALF_WIDTH, "min_cases": 8})
    assert (n, reason) == (28, "half_width")          # neither min_cases nor the cap
    st = stop.manifest["stopped"]
    assert st["reason"] == "half_width" and st["cases"] == n and st["chunks"] == n // 4
    # the stored sample is exactly cases 0..n-1, the same results as the cap run's
    assert stop.cases["case_id"].tolist() == list(range(n))
    pd.testing.assert_frame_equal(stop.cases, cap.cases.iloc[:n].reset_index(drop=True),
                                  check_exact=True)
    own = stop.cases["converged"].to_numpy(bool)
    assert _first_stop(own, 4, {"half_width": HALF_WIDTH, "min_cases": 8}) == (n, "half_width")
    k = int(own.sum())
    lo, hi = scipy_wilson(k, n)
    assert st["converged"] == k and st["rate"] == k / n
    assert np.allclose(st["ci95"], [lo, hi], rtol=0, atol=1e-12)
    assert abs(st["half_width"] - (hi - lo) / 2) <= 1e-12
    assert sorted(p.name for p in (runs["stop"] / "cases").iterdir()) == [
        f"chunk-{i:05d}.parquet" for i in range(n // 4)]


def test_the_cap_is_honoured(runs):
    cap = load(runs["cap"])
    st = cap.manifest["stopped"]
    assert st["reason"] == "cap" and st["cases"] == 48 and st["chunks"] == 12
    assert cap.complete and cap.cases["case_id"].tolist() == list(range(48))
    assert runs["cap_json"]["complete"] and runs["cap_json"]["stopped"]["reason"] == "cap"


def test_joblib_waves_stop_at_the_same_point(runs):
    """joblib, 2 workers: waves of 2 chunks, the rule checked on the prefix; the same stop and
    bitwise the same case files as the local run (chunks finished beyond the stop dropped)."""
    a, b = load(runs["stop"]), load(runs["joblib"])
    assert b.manifest["stopped"] == a.manifest["stopped"] and b.complete
    assert _files(runs["joblib"]) == _files(runs["stop"])


def test_status_summary_and_resume_agree(env, runs):
    d = str(runs["stop"])
    s = runs["stop_json"]
    assert s["complete"] and s["cases"] == 28 and s["cases_planned"] == 48
    assert s["stopped"]["reason"] == "half_width"
    st = last_json(cli("campaign", "status", d, "--json").stdout)
    assert st["complete"] and st["cases"] == 28 and st["chunks_done"] == 7
    assert st["n_chunks"] == 12 and st["stopped"] == s["stopped"]
    text = cli("campaign", "status", d).stdout
    assert "complete, 7/12 chunks, 28 of 48 cases" in text and "stopped (half_width)" in text
    summ = cli("results", "summary", d).stdout
    assert "INCOMPLETE" not in summ and "stopped (half_width)" in summ and "at 28 cases" in summ
    assert last_json(cli("results", "summary", d, "--json").stdout)["complete"]
    assert load(d).complete
    # resume: nothing to do, nothing changed (the case files bitwise; the manifest but for the
    # run it logs)
    before, man = _files(runs["stop"]), json.loads((runs["stop"] / "manifest.json").read_text())
    p = sfrj(env, "campaign", "resume", d, "--no-progress")
    assert "nothing to do" in p.stderr and "INCOMPLETE" not in p.stdout
    after = json.loads((runs["stop"] / "manifest.json").read_text())
    assert _files(runs["stop"]) == before
    assert after["runs"][-1]["chunks_missing"] == 0
    for key in ("stopped", "chunks_done", "complete", "spec", "spec_hash"):
        assert after[key] == man[key]


def test_interrupted_run_resumes_to_the_same_stop(env, runs, tmp_path):
    """SIGKILL at the start of chunk 3 (the documented fault hook), then resume: the rule goes
    on from the 3 chunks written to the same stop, bitwise the same case files."""
    d = tmp_path / "killed"
    marker = tmp_path / "marker"
    sfrj(env, *BASE, *RULE, "--out", str(d), rc=-9, extra_env={KILL: f"3:{marker}"})
    assert marker.exists() and not load(d).complete
    assert "stopped" not in json.loads((d / "manifest.json").read_text())
    assert "INCOMPLETE" in cli("campaign", "status", str(d)).stdout
    sfrj(env, "campaign", "resume", str(d), "--no-progress")
    c = load(d)
    assert c.complete and c.manifest["stopped"] == load(runs["stop"]).manifest["stopped"]
    assert _files(d) == _files(runs["stop"])


def test_resume_after_a_kill_past_the_stop_point(env, runs, tmp_path):
    """A run killed after writing chunks beyond the stop point (a parallel wave) and before
    recording the stop: resume finds the stop on the prefix, drops the extra chunks and ends
    with the same sample. Built from the stopped run plus the cap run's chunks 7-9 (the same
    cases: the chunk size and the seed are the same), the stop record removed."""
    d = tmp_path / "past"
    shutil.copytree(runs["stop"], d)
    for i in (7, 8, 9):
        name = f"chunk-{i:05d}.parquet"
        shutil.copy(runs["cap"] / "cases" / name, d / "cases" / name)
    man = json.loads((d / "manifest.json").read_text())
    want = man.pop("stopped")
    man["complete"] = False
    (d / "manifest.json").write_text(json.dumps(man))
    assert not load(d).complete            # no stop recorded: not complete, whatever is there
    sfrj(env, "campaign", "resume", str(d), "--no-progress")
    c = load(d)
    assert c.complete and c.manifest["stopped"] == want
    assert _files(d) == _files(runs["stop"])


def test_max_fail_rate_decides(env, tmp_path):
    """max_fail_rate = 0.05: about a third of the cases fail, so the failure rate's interval
    lies above 0.05 as soon as min_cases allows (recomputed with scipy)."""
    d = tmp_path / "mfr"
    s = last_json(sfrj(env, *BASE, "--set", "stopping.max_fail_rate=0.05",
                       "--set", "stopping.min_cases=8", "--out", str(d)).stdout)
    c = load(d)
    st = c.manifest["stopped"]
    conv = c.cases["converged"].to_numpy(bool)
    assert (st["cases"], st["reason"]) == _first_stop(conv, 4, {"max_fail_rate": 0.05,
                                                                "min_cases": 8})
    assert st["decided"] == "above" and st["cases"] == len(conv) and s["complete"]
    flo, fhi = scipy_wilson(int((~conv).sum()), len(conv))
    assert np.allclose(st["fail_ci95"], [flo, fhi], rtol=0, atol=1e-12) and flo > 0.05


def test_convergence_plot_renders(env, runs, tmp_path):
    """For stopping campaigns (stop point and target marked) and for any other campaign."""
    plain = tmp_path / "plain"
    sfrj(env, *BASE[:4], "8", *BASE[5:], "--out", str(plain))
    assert "stopping" not in load(plain).spec
    for which, d in (("stop", runs["stop"]), ("cap", runs["cap"]), ("plain", plain)):
        png = tmp_path / f"{which}.png"
        p = cli("plot", str(d), "--kind", "convergence", "--out", str(png))
        assert p.stdout.strip() == str(png)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_completeness_rule():
    """campaigns.results.stopping.complete: a stop recorded and exactly its prefix of chunks present."""
    spec = {"cases": 12, "chunk": 4, "stopping": {"half_width": 0.1, "min_cases": 1}}
    assert not complete(spec, {}, [0, 1, 2])                       # no stop recorded
    assert complete(spec, {"stopped": {"chunks": 2}}, [0, 1])
    assert not complete(spec, {"stopped": {"chunks": 2}}, [0])     # a chunk of the sample lost
    assert not complete(spec, {"stopped": {"chunks": 2}}, [0, 1, 2])   # one beyond it left
    plain = {"cases": 12, "chunk": 4}
    assert complete(plain, {}, [0, 1, 2]) and not complete(plain, {}, [0, 2])
    # chunks arriving out of order are checked in case-id order: 4/4 converged has half-width
    # 0.245 <= 0.25, so the stop is after chunk 0 although chunk 1 arrived first
    s = Stopper({**spec, "stopping": {"half_width": 0.25, "min_cases": 1}})
    s.add(1, [True] * 4)
    assert s.advance() is None and s.checked == 0
    s.add(0, [True] * 4)
    st = s.advance()
    assert st["chunks"] == 1 and st["cases"] == 4 and not s.wanted(1) and s.wanted(0)
