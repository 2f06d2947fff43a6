"""Grid campaigns (docs/studies.md §1): the slow twin is the cell run as its own campaign.

A grid's cell must equal, bitwise, the campaign :func:`campaigns.specs.spec.cell_spec` describes (the
spec with the cell's values and ``cases = draws``): the same sampled inputs (common random
numbers keyed by the draw), the same noise, the same results, although the grid runs the cell
batched with other cells (a batch of another size: the loop's numbers do not depend on the batch
from ``loop.MIN_SHARD`` cases up, docs/contracts.md §6). Exact equality is the tolerance: any
difference is a bug in the grouping, the keys or the padding.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pandas as pd
import pytest
from conftest import main_rc

import campaigns
from campaigns import api
from campaigns import specs as specmod
from campaigns.core.errors import BadInput

BASE = {
    "name": "grid-test", "steps": 60, "histories": "all", "chunk": 6,
    "convergence": {"window": 10},
    "params": {"alpha": {"dist": "truncnorm", "mean": 4.44e-7, "std": 4.44e-8,
                         "lo": 3e-7, "hi": 6e-7},
               "eta_c": {"dist": "uniform", "lo": 0.7, "hi": 0.8}},
    # 2 controllers x 2 values of sigma_v x 3 draws = 12 cases in chunks of 6: chunk 0 holds
    # the dmac cells, chunk 1 the pi cells, and each cell is batched with another one. The
    # excitation sigma_v reaches both kinds, so every cell is a campaign of its own (R_1 would
    # be refused in a pi cell's own campaign: pi does not read it)
    "grid": {"draws": 3, "controller": ["dmac", "pi"], "params": {"sigma_v": [5e-4, 2e-3]}},
}


def _frame_without(df: pd.DataFrame, cols) -> pd.DataFrame:
    return df.drop(columns=[c for c in cols if c in df.columns]).reset_index(drop=True)


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid") / "g"
    return campaigns.run(copy.deepcopy(BASE), out=out, progress=False)


def test_grid_layout_and_common_random_numbers(grid_run):
    c = grid_run
    cases = c.cases
    assert c.spec["cases"] == 12 and specmod.n_cells(c.spec) == 4
    assert cases["case_id"].tolist() == list(range(12))
    assert cases["cell"].tolist() == [i // 3 for i in range(12)]
    assert cases["draw"].tolist() == [i % 3 for i in range(12)]
    assert cases["controller"].tolist() == ["dmac"] * 6 + ["pi"] * 6     # first axis slowest
    assert cases["sigma_v"].tolist() == [5e-4] * 3 + [2e-3] * 3 + [5e-4] * 3 + [2e-3] * 3
    # common random numbers: draw i has the same sampled inputs in every cell
    for col in ("alpha", "eta_c"):
        per_draw = cases.pivot(index="draw", columns="cell", values=col).to_numpy()
        assert (per_draw == per_draw[:, :1]).all(), col
        assert len(np.unique(per_draw[:, 0])) == 3, col


@pytest.mark.parametrize("cell", [1, 2])
def test_cell_equals_its_own_campaign_bitwise(grid_run, cell, tmp_path):
    c = grid_run
    own_spec = specmod.cell_spec(c.spec, cell)
    assert own_spec["cases"] == 3 and "grid" not in own_spec
    own = campaigns.run(own_spec, out=tmp_path / "own", progress=False)
    grid_cases = c.cases[c.cases["cell"] == cell]
    a = _frame_without(grid_cases, ["case_id", "cell", "draw"])
    b = _frame_without(own.cases, ["case_id"])
    pd.testing.assert_frame_equal(a[b.columns], b, check_exact=True)
    ids = grid_cases["case_id"].tolist()
    ha = c.histories(ids).drop(columns=["case_id"]).reset_index(drop=True)
    hb = own.histories().drop(columns=["case_id"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(ha, hb, check_exact=True)


def test_grid_resumes_per_chunk_bitwise(grid_run, tmp_path):
    out = tmp_path / "g"
    first = campaigns.run(copy.deepcopy(BASE), out=out, progress=False)
    first.store.remove_chunk(1)
    again = api.resume(out, progress=False)
    pd.testing.assert_frame_equal(again.cases, grid_run.cases, check_exact=True)


def test_resolved_grid_spec_is_stable():
    s = specmod.resolve(copy.deepcopy(BASE))
    assert specmod.spec_hash(specmod.resolve(s)) == specmod.spec_hash(s)   # resume re-resolves
    assert s["grid"]["axes"][1] == {"key": "params.sigma_v", "name": "sigma_v",
                                    "values": [5e-4, 2e-3]}
    # a quoted dotted key is the same axis as a nested table
    flat = copy.deepcopy(BASE)
    flat["grid"] = {"draws": 3, "controller": ["dmac", "pi"], "params.sigma_v": [5e-4, 2e-3]}
    assert specmod.spec_hash(specmod.resolve(flat)) == specmod.spec_hash(s)


def test_effect_switch_axis_drops_the_magnitudes_of_a_switched_off_effect():
    raw = copy.deepcopy(BASE)
    raw["effects"] = {"actuator": True}
    raw["params"]["tau_a_s"] = 0.1
    raw["grid"] = {"draws": 2, "effects": {"actuator": [True, False]}}
    s = specmod.resolve(raw)
    on, off = specmod.cell_spec(s, 0), specmod.cell_spec(s, 1)
    assert on["params"]["tau_a_s"] == {"dist": "fixed", "value": 0.1}
    assert "tau_a_s" not in off["params"] and off["effects"]["actuator"] is False
    from campaigns.execution.grid import static_key

    assert static_key(on) != static_key(off)                    # two compiled batches
    assert static_key(specmod.cell_spec(specmod.resolve(copy.deepcopy(BASE)), 0)) == \
        static_key(specmod.cell_spec(specmod.resolve(copy.deepcopy(BASE)), 1))  # sigma_v: batched


BAD = [
    ({"controller": ["dmac"]}, "grid.draws"),
    ({"draws": 0, "controller": ["dmac"]}, "grid.draws"),
    ({"draws": 2}, "grid"),
    ({"draws": 2, "steps": [10, 20]}, "grid.steps"),
    ({"draws": 2, "controller": []}, "grid.controller"),
    ({"draws": 2, "controller": ["dmac", "dmac"]}, "grid.controller"),
    ({"draws": 2, "controller": ["dmac", "lqr"]}, "grid.controller[1]"),
    ({"draws": 2, "params": {"R_1": [1.0, -1.0]}}, "grid.params.R_1[1]"),
    ({"draws": 2, "params": {"R_1": [[1.0]]}}, "grid.params.R_1[0]"),
    ({"draws": 2, "params": {"tau_a_s": [0.1]}}, "grid.params.tau_a_s[0]"),
]


@pytest.mark.parametrize(("grid", "field"), BAD)
def test_bad_grids_name_the_field(grid, field):
    raw = dict(copy.deepcopy(BASE), grid=grid)
    with pytest.raises(BadInput) as exc:
        specmod.resolve(raw)
    assert exc.value.field == field, str(exc.value)


def test_bad_grid_cases_and_sweep():
    with pytest.raises(BadInput) as exc:
        specmod.resolve(dict(copy.deepcopy(BASE), cases=5))
    assert exc.value.field == "cases" and "12" in exc.value.allowed
    with pytest.raises(BadInput) as exc:
        specmod.resolve(dict(copy.deepcopy(BASE), sweep={"R_1": [1.0, 2.0]}))
    assert exc.value.field == "grid"
    with pytest.raises(BadInput) as exc:
        specmod.resolve(dict(copy.deepcopy(BASE), stopping={"half_width": 0.05}))
    assert exc.value.field == "stopping"


def test_bad_grid_on_the_command_line_exits_2(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('steps = 60\n[grid]\ndraws = 2\n[grid.params]\nR_2 = [1.0, 0.0]\n')
    rc = main_rc(["campaign", "run", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "grid.params.R_2[1]" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_grid_manifest_records_the_axes(grid_run):
    m = json.loads((grid_run.root / "manifest.json").read_text())
    assert [a["name"] for a in m["spec"]["grid"]["axes"]] == ["controller", "sigma_v"]
