"""The adaptation study (docs/studies.md §8): its summary is the grid campaigns' case tables,
recomputed here with pandas and scipy (exact: the same counts), its threshold rule on
hand-made rows, its files, a rerun that does no work, and its bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import main_rc
from scipy.stats import binomtest

from campaigns import api
from campaigns.studies.adaptation import (
    EFFECTS,
    THRESHOLD,
    THRESHOLD_COLUMNS,
    effect_spec,
    reading,
    run_study,
    thresholds,
)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "s"
    s = run_study(out, controllers=("pi", "dmac"), effects=["actuator-lag"], draws=4, steps=80,
                  progress=False, pi_family=False)
    return out, s


def test_summary_is_the_case_tables(study):
    out, s = study
    c = api.load(out / "actuator-lag")
    assert c.complete and len(c.cases) == 6 * 2 * 4           # 6 lags x 2 controllers x 4
    rows = s["effects"]["actuator-lag"]["rows"]
    assert len(rows) == 12
    for r in rows:
        sub = c.cases[(c.cases["tau_a_s"] == r["value"]) & (c.cases["controller"] ==
                                                             r["controller"])]
        feas = sub[sub["feasible"]]
        k, n = int(feas["converged"].sum()), len(feas)
        assert (r["cases"], r["feasible_cases"], r["converged"]) == (len(sub), n, k)
        assert r["rate"] == k / n
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        np.testing.assert_allclose(r["ci95"], [ci.low, ci.high], atol=1e-12)
    # every cell saw the same draws (common random numbers)
    a = c.cases.pivot(index="draw", columns="cell", values="alpha").to_numpy()
    assert (a == a[:, :1]).all()
    assert (out / "figures" / "actuator-lag.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "summary.json").read_text())["effects"]["actuator-lag"][
        "holds_up_to"] == s["effects"]["actuator-lag"]["holds_up_to"]
    lines = (out / "thresholds.csv").read_text().splitlines()
    assert lines[0] == ",".join(THRESHOLD_COLUMNS) and len(lines) == 3
    # each threshold with the rate and its Wilson interval there, read back with every digit
    import csv

    es = s["effects"]["actuator-lag"]
    for row in csv.DictReader(lines):
        ctrl, v = row["controller"], es["holds_up_to"][row["controller"]]
        if v is None:
            continue
        r = next(x for x in es["rows"] if x["controller"] == ctrl and x["value"] == v)
        assert float(row["rate_at_threshold"]) == r["rate"]
        assert [float(row["ci95_lo"]), float(row["ci95_hi"])] == list(r["ci95"])
        assert float(row["holds_to"]) == es["readings"][ctrl]["holds_to"]


def test_rerun_does_no_work_and_agrees(study):
    out, s = study
    before = {p: p.stat().st_mtime_ns for p in (out / "actuator-lag" / "cases").iterdir()}
    again = run_study(out, controllers=("pi", "dmac"), effects=["actuator-lag"], draws=4,
                      steps=80, progress=False, pi_family=False)
    assert again["effects"] == s["effects"]
    assert {p: p.stat().st_mtime_ns for p in (out / "actuator-lag" / "cases").iterdir()} == before


def test_thresholds_walk_up_from_the_first_value():
    rows = [{"value": v, "rate": r} for v, r in [(0, 1.0), (1, 0.96), (2, 0.5), (3, 1.0)]]
    assert thresholds(rows, [0, 1, 2, 3]) == 1          # stops at the first failure
    assert thresholds([{"value": 0, "rate": THRESHOLD - 1e-9}], [0]) is None
    assert thresholds([{"value": 0, "rate": None}], [0]) is None   # no feasible case


def test_two_sided_reading_around_the_nominal_value():
    """k_e-like: values on both sides of the nominal 1; held from 0.5 to 3, failing at 0.25
    and 4; the intervals travel with the rates."""
    values = [0.25, 0.5, 1.0, 2.0, 3.0, 4.0]
    rates = [0.5, 0.97, 1.0, 0.99, 0.95, 0.2]
    rows = [{"value": v, "rate": r, "ci95": (r - 0.01, min(r + 0.01, 1.0))}
            for v, r in zip(values, rates, strict=True)]
    got = reading(rows, values, 1.0)
    assert (got["holds_from"], got["holds_to"]) == (0.5, 3.0)
    assert got["fails_after"]["value"] == 4.0 and got["fails_after"]["rate"] == 0.2
    assert got["fails_before"]["value"] == 0.25
    assert got["at_to"]["ci95"] == [0.94, 0.96]
    assert thresholds(rows, values) is None          # the walk from the first value fails at once
    # the nominal value itself failing: nothing held on either side
    rows[2]["rate"] = 0.5
    got = reading(rows, values, 1.0)
    assert got["holds_from"] is None and got["holds_to"] is None
    assert got["fails_after"]["value"] == 1.0


def test_every_sweep_resolves_as_a_grid():
    from campaigns import specs as specmod

    for e in EFFECTS:
        s = specmod.resolve(effect_spec(e, ["pi", "dmac"], draws=2, steps=100))
        assert specmod.n_cells(s) == 2 * len(EFFECTS[e]["values"]), e


@pytest.mark.parametrize(("argv", "field"), [
    (["--effects", "warp-drive"], "--effects"),
    (["--controllers", "pi,lqr"], "--controllers"),
    (["--draws", "0"], "--draws"),
])
def test_bad_study_input_exits_2(tmp_path, capsys, argv, field):
    rc = main_rc(["study", "adaptation", "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and len(err.strip().splitlines()) == 1


def test_pi_family_and_tradeoff_plane(tmp_path):
    from campaigns.studies.adaptation import PI_FAMILY

    s = run_study(tmp_path / "f", controllers=("pi-raw",), effects=["actuator-delay"], draws=2,
                  steps=80, progress=False)
    es = s["effects"]["actuator-delay"]
    fam = api.load(tmp_path / "f" / "actuator-delay-pi-family")
    assert fam.spec["controller"] == PI_FAMILY[0]
    assert len(fam.cases) == len(EFFECTS["actuator-delay"]["values"]) * len(PI_FAMILY[1]) * 2
    # each family row is its cells' feasible counts; x1 is the main sweep's pi-raw
    for r in es["pi_family"]["rows"]:
        sub = fam.cases[(fam.cases["effects_actuator_delay_steps"] == r["value"])
                        & (fam.cases["controller_options_gain_scale"] == r["gain_scale"])]
        assert r["converged"] == int((sub["converged"] & sub["feasible"]).sum())
    scales = [p["gain_scale"] for p in es["pi_family"]["points"]]
    assert scales == sorted([*PI_FAMILY[1], 1.0], reverse=True)
    one = next(p for p in es["pi_family"]["points"] if p["gain_scale"] == 1.0)
    own = es["adaptive_points"][0]
    assert own["controller"] == "pi-raw"
    assert (one["holds_up_to"], one["nominal_settle_step"]) == (own["holds_up_to"],
                                                                 own["nominal_settle_step"])
    assert (tmp_path / "f" / "figures" / "actuator-delay-tradeoff.png").stat().st_size > 0
