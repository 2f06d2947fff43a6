"""Labelled results and plots (docs/studies.md §6): ``Campaign.to_xarray``, ``results summary
--by`` and the ``heatmap``, ``ecdf`` and ``tornado`` figures.

Two kinds of data:

- a real tiny campaign, the ``sensitivity`` built-in at 12 cases x 60 steps in two chunks of 6,
  window 10 (points R_theta x 5, lam x 5, R_1 = 0.01 (not converged) and 0.1): its ``to_xarray`` against
  ``c.cases`` and ``c.histories()`` (exact), its grouped summary against a pandas groupby and
  ``scipy.stats.binomtest(...).proportion_ci(method="wilson")``, its ECDF lines against
  ``scipy.stats.ecdf``, its tornado bars against a groupby, and the CLI end to end;
- synthetic grid case tables built as the grid contract says (``spec["grid"] = {"axes": [...],
  "draws": D}``, ``case_id = cell * D + draw``, the cell in C order over the axes, columns
  ``cell``, ``draw`` and one per axis), on a resolved spec: the reshaping against a pandas
  groupby (exact), the heat map's image against it, and the same table written as a campaign
  directory for the CLI.

Every comparison is exact (``array_equal``) except the Wilson bounds against SciPy: the same
formula in another arrangement of floating-point operations, so equal to 1e-12 absolute.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from conftest import cli, last_json

from campaigns import specs as S
from campaigns.api import load, run
from campaigns.core.errors import BadInput
from campaigns.results import figures as F
from campaigns.results.analysis import summarize, summarize_by
from campaigns.results.labelled import cases_dataset, list_columns
from campaigns.results.store import Store

PNG = b"\x89PNG\r\n\x1a\n"
STEPS = 60
#: the Wilson bounds: ours (analysis.wilson) vs SciPy's, one formula written two ways
WILSON_ATOL = 1e-12


@pytest.fixture(scope="module")
def sens(tmp_path_factory):
    """The real sensitivity campaign, 12 cases x 60 steps, 2 chunks, histories kept; a window of
    10 steps, so that R_1 = 0.1 (in the band from step 22) converges and R_1 = 0.01 does not."""
    out = tmp_path_factory.mktemp("labelled") / "sens"
    return run("sensitivity", out=out, progress=False, cases=12, chunk=6, steps=STEPS,
               convergence={"window": 10})


# --- to_xarray on a real campaign ---------------------------------------------------------------
def test_to_xarray_is_the_case_table(sens):
    cases = sens.cases
    ds = sens.to_xarray()
    assert dict(ds.sizes) == {"case": 12, "segment": 1}
    assert np.array_equal(ds["case_id"].values, cases["case_id"].to_numpy())
    lists = list_columns(cases)
    assert set(lists) == {"commands_N", "segment_steps", "segment_converged",
                          "segment_settle_steps", "segment_overshoot", "segment_iae_N_s",
                          "segment_iae_rel_s"}
    assert set(ds.data_vars) == set(cases.columns) - {"case_id"}
    for col in cases.columns.drop("case_id"):
        got = ds[col].values
        if col in lists:                       # (case, segment), one entry per segment
            assert ds[col].dims == ("case", "segment")
            want = np.stack([np.asarray(v) for v in cases[col]])
        else:
            assert ds[col].dims == ("case",)
            want = cases[col].to_numpy()
            if want.dtype != object:
                assert got.dtype == want.dtype, col      # bool stays bool, int64 int64
        assert np.array_equal(got, want), col
    assert ds.attrs["skipped_columns"] == "" and ds.attrs["complete"] == 1
    assert ds.attrs["campaign"] == "sensitivity"
    row = ds.sel(case_id=10)                   # case_id indexes the case dimension
    assert row["varied"].item() == "R_1" and row["varied_value"].item() == 0.01
    assert not bool(row["converged"])
    sub = sens.to_xarray(variables=["converged", "commands_N"])
    assert set(sub.data_vars) == {"converged", "commands_N"}
    with pytest.raises(BadInput) as e:
        sens.to_xarray(variables=["nope"])
    assert e.value.field == "variables" and "converged" in e.value.allowed


def test_to_xarray_histories_are_the_histories(sens):
    h = sens.histories()
    ds = sens.to_xarray(histories=True)
    assert ds.sizes["k"] == STEPS and ds.sizes["case"] == 12
    assert np.array_equal(ds["k"].values, np.arange(STEPS))
    hist_cols = [c for c in h.columns if c not in ("case_id", "k")]
    assert len(hist_cols) >= 20
    for col in hist_cols:
        name = f"{col}_k" if col in sens.cases.columns else col
        assert ds[name].dims == ("case", "k")
        got = ds[name].values.reshape(-1)          # case-major, k fastest: the long order
        assert got.dtype == h[col].to_numpy().dtype, col
        assert np.array_equal(got, h[col].to_numpy()), col
    assert np.array_equal(np.repeat(ds["case_id"].values, STEPS), h["case_id"].to_numpy())
    # only what is asked for, read from the Parquet with only those columns
    sub = sens.to_xarray(histories=True, variables=["thrust_N", "converged"])
    assert set(sub.data_vars) == {"thrust_N", "converged"}
    assert np.array_equal(sub["thrust_N"].values, ds["thrust_N"].values)


def test_to_xarray_histories_refused_without_histories(sens, tmp_path):
    """The real case table stored again as a campaign that kept no histories."""
    spec = S.load("sensitivity", {"cases": 12, "chunk": 12, "steps": STEPS,
                                  "histories": "none"})
    st = Store(tmp_path / "nohist")
    st.create(spec, None, "")
    st.write_chunk(0, sens.cases)
    c = load(st.root)
    assert np.array_equal(c.to_xarray()["converged"].values, sens.cases["converged"].to_numpy())
    with pytest.raises(BadInput) as e:
        c.to_xarray(histories=True)
    assert e.value.field == "histories" and "--histories all" in e.value.allowed


# --- the grid reshaping, on synthetic grid case tables ------------------------------------------
def _grid_spec(axes, draws, **over):
    spec = S.load("mc-alpha-eta", {"steps": STEPS, "histories": "none", **over})
    spec = dict(spec, grid={"axes": axes, "draws": draws})
    spec["cases"] = int(np.prod([len(a["values"]) for a in axes])) * draws
    spec["chunk"] = spec["cases"]
    return spec


AXES2 = [{"key": "params.R_1", "name": "R_1", "values": [0.1, 1.0, 10.0]},
         {"key": "controller", "name": "controller", "values": ["dmac", "pi"]}]
AXES3 = AXES2 + [{"key": "params.R_2", "name": "R_2", "values": [0.5, 2.0]}]


def _grid_cases(axes, draws, seed=0):
    """A case table following the grid contract: case_id = cell * draws + draw, the cell in C
    order over the axes (last fastest), columns cell, draw and one per axis."""
    rng = np.random.default_rng(seed)
    shape = tuple(len(a["values"]) for a in axes)
    n = int(np.prod(shape)) * draws
    ids = np.arange(n, dtype=np.int64)
    cell, draw = ids // draws, ids % draws
    pos = np.unravel_index(cell, shape)
    df = pd.DataFrame({"case_id": ids, "cell": cell, "draw": draw})
    for a, p in zip(axes, pos, strict=True):
        df[a["name"]] = np.asarray(a["values"])[p]
    conv = rng.random(n) < 0.6
    df["alpha"] = rng.normal(4.44e-7, 4e-8, n)
    df["eta_c"] = rng.normal(0.75, 0.05, n)
    df["converged"] = conv
    df["status"] = np.where(conv, "converged", "not_converged")
    df["feasible"] = rng.random(n) < 0.9
    df["settle_step"] = np.where(conv, rng.integers(0, 40, n), -1).astype(np.int64)
    df["final_abs_error_N"] = rng.uniform(0.001, 2.0, n)
    df["commands_N"] = [[100.0] for _ in range(n)]
    df["segment_steps"] = [[STEPS] for _ in range(n)]
    df["segment_settle_steps"] = [[int(s)] for s in df["settle_step"]]
    return df


class Synthetic:
    """What the figure functions read of a campaign: ``.cases`` and ``.spec`` (and ``.root``
    for render's messages)."""

    def __init__(self, cases, spec):
        self.cases, self.spec, self.root = cases, spec, "synthetic"


def test_grid_reshape_matches_groupby():
    draws = 7
    df = _grid_cases(AXES2, draws)
    ds = cases_dataset(df, _grid_spec(AXES2, draws))
    assert ds["converged"].dims == ("R_1", "controller", "draw")
    assert ds["commands_N"].dims == ("R_1", "controller", "draw", "segment")
    assert ds["R_1"].values.tolist() == [0.1, 1.0, 10.0]
    assert ds["controller"].values.tolist() == ["dmac", "pi"]
    assert ds["R_1"].attrs["key"] == "params.R_1"
    assert ds["converged"].dtype == bool and ds["settle_step"].dtype == np.int64
    # the axis columns, cell and draw are the dimensions' coordinates, not variables
    assert not {"R_1", "controller", "cell", "draw", "case_id"} & set(ds.data_vars)
    # every case at its place
    for row in df.itertuples(index=False):
        at = ds.sel(R_1=row.R_1, controller=row.controller, draw=row.draw)
        assert int(at["case_id"]) == row.case_id and int(at["cell"]) == row.cell
        assert bool(at["converged"]) == row.converged
        assert at["final_abs_error_N"].item() == row.final_abs_error_N
        assert at["status"].item() == row.status
    # the rate map against pandas: sums of 0/1 are exact in float64, and so is each k / n
    rate = ds["converged"].mean("draw").to_series()
    want = df.groupby(["R_1", "controller"])["converged"].mean()
    assert np.array_equal(rate.to_numpy(), want.reindex(rate.index).to_numpy())
    settle = ds["settle_step"].where(ds["converged"]).median("draw").to_series()
    want = df[df["converged"]].groupby(["R_1", "controller"])["settle_step"].median()
    assert np.array_equal(settle.to_numpy(), want.reindex(settle.index).to_numpy())


def test_grid_reshape_histories():
    """Histories of a grid: (axes..., draw, k), each case's steps at its cell and draw."""
    draws, steps = 3, 5
    df = _grid_cases(AXES2, draws)
    k = np.tile(np.arange(steps), len(df))
    ids = np.repeat(df["case_id"].to_numpy(), steps)
    h = pd.DataFrame({"case_id": ids, "k": k, "thrust_N": ids * 10.0 + k,
                      "gain_accepted": (ids + k) % 2 == 0})
    ds = cases_dataset(df, _grid_spec(AXES2, draws), histories=h.sample(frac=1, random_state=0))
    assert ds["thrust_N"].dims == ("R_1", "controller", "draw", "k")
    assert ds["gain_accepted"].dtype == bool
    for row in df.itertuples(index=False):
        at = ds.sel(R_1=row.R_1, controller=row.controller, draw=row.draw)
        assert np.array_equal(at["thrust_N"].values, row.case_id * 10.0 + np.arange(steps))
        assert np.array_equal(at["gain_accepted"].values, (row.case_id + np.arange(steps)) % 2
                              == 0)


def test_grid_reshape_incomplete_and_inconsistent():
    draws = 4
    df = _grid_cases(AXES2, draws)
    spec = _grid_spec(AXES2, draws)
    part = df[df["case_id"] % 5 != 0]               # cases missing: holes are NaN
    ds = cases_dataset(part, spec)
    assert ds.attrs["complete"] == 0 and ds["converged"].dtype == np.float64
    assert int(ds["converged"].isnull().sum()) == int((df["case_id"] % 5 == 0).sum())
    rate = ds["converged"].mean("draw").to_series()       # NaN skipped: the rate of the present
    want = part.groupby(["R_1", "controller"])["converged"].mean()
    assert np.array_equal(rate.to_numpy(), want.reindex(rate.index).to_numpy())
    bad = df.copy()
    bad.loc[3, "R_1"] = 99.0                        # an axis column off its cell's value
    with pytest.raises(BadInput, match="R_1"):
        cases_dataset(bad, spec)
    bad = df.copy()
    bad["case_id"] = bad["case_id"][::-1].to_numpy()
    with pytest.raises(BadInput, match="cell \\* draws \\+ draw"):
        cases_dataset(bad, spec)


def test_heatmap_figure_is_the_rate_map(tmp_path):
    draws = 5
    df = _grid_cases(AXES2, draws)
    c = Synthetic(df, _grid_spec(AXES2, draws))
    want = df.groupby(["R_1", "controller"])["converged"].mean().unstack("controller")
    fig = F.heatmap_figure(c)
    img = fig.axes[0].images[0].get_array()
    assert np.array_equal(np.asarray(img), want.loc[[0.1, 1.0, 10.0], ["dmac", "pi"]].to_numpy())
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["dmac", "pi"]
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["0.1", "1", "10"]
    assert len(fig.axes[0].texts) == 6             # one rate label per cell
    F.pyplot().close(fig)
    # the transposed map
    rate, n = F.rate_map(c, ["controller", "R_1"])
    assert rate.dims == ("controller", "R_1") and int(n.min()) == int(n.max()) == draws
    assert np.array_equal(rate.values, want.T.to_numpy())
    path = F.render(c, "heatmap", tmp_path / "heat.png")
    assert path.read_bytes()[:8] == PNG
    assert "heatmap" in F.kinds_for(c)


def test_heatmap_of_three_axes_needs_by():
    draws = 3
    df = _grid_cases(AXES3, draws)
    c = Synthetic(df, _grid_spec(AXES3, draws))
    with pytest.raises(BadInput) as e:
        F.rate_map(c)
    assert e.value.field == "--by" and "R_1, controller, R_2" in e.value.allowed
    for by in (["R_1"], ["R_1", "alpha"], ["R_1", "R_1"]):
        with pytest.raises(BadInput) as e:
            F.rate_map(c, by)
        assert e.value.field == "--by"
    # two axes mapped, the third (and the draws) pooled: the rate over all their cases
    rate, n = F.rate_map(c, ["R_2", "R_1"])
    want = df.groupby(["R_2", "R_1"])["converged"].mean().unstack("R_1")
    assert np.array_equal(rate.values, want.to_numpy())
    assert int(n.min()) == int(n.max()) == 2 * draws
    assert "heatmap" not in F.kinds_for(c)         # auto: 2-D grids only
    fig = F.heatmap_figure(c, ["R_2", "R_1"])
    assert "pooled over controller" in fig.axes[0].get_title()
    F.pyplot().close(fig)


# --- grouped summaries --------------------------------------------------------------------------
def _check_groups(groups, cases, by):
    """Each group's counts, rates, Wilson intervals and medians, recomputed."""
    want = cases.groupby(by, sort=True)
    assert len(groups) == want.ngroups
    for g, (key, sub) in zip(groups, want, strict=True):
        key = key if isinstance(key, tuple) else (key,)
        assert tuple(g["group"][b] for b in by) == key
        n, k = len(sub), int(sub["converged"].sum())
        assert (g["cases"], g["converged"]) == (n, k)
        assert g["rate"] == k / n
        ci = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        np.testing.assert_allclose(g["ci95"], [ci.low, ci.high], rtol=0, atol=WILSON_ATOL)
        feas = sub[sub["feasible"]]
        kf = int(feas["converged"].sum())
        assert g["feasible_cases"] == len(feas) and g["converged_feasible"] == kf
        settle = sub.loc[sub["converged"], "settle_step"]
        assert g["settle_step_median"] == (float(settle.median()) if len(settle) else None)


def test_summarize_by_matches_groupby(sens):
    cases = sens.cases
    for by in (["varied"], ["varied", "varied_value"], ["converged"]):
        groups = summarize_by(cases, "sensitivity", by)
        _check_groups(groups, cases, by)
        for g in groups:                                   # summarize() itself, per group
            sub = cases
            for b in by:
                sub = sub[sub[b] == g["group"][b]]
            assert {k: v for k, v in g.items() if k != "group"} == summarize(sub, "sensitivity")
    grid = _grid_cases(AXES2, 6)
    _check_groups(summarize_by(grid, "g", ["R_1", "controller"]), grid, ["R_1", "controller"])
    for bad in ("nope", "commands_N"):                     # unknown, and list-valued
        with pytest.raises(BadInput) as e:
            summarize_by(cases, "sensitivity", [bad])
        assert e.value.field == "--by" and "varied_value" in e.value.allowed


def test_results_summary_by_cli(sens):
    d = str(sens.root)
    p = cli("results", "summary", d, "--by", "varied,varied_value", "--json")
    groups = json.loads(p.stdout.strip().splitlines()[-1])
    assert isinstance(groups, list) and len(groups) == 12
    _check_groups(groups, sens.cases, ["varied", "varied_value"])
    p = cli("results", "summary", d, "--by", "varied")
    lines = p.stdout.strip().splitlines()
    assert lines[0] == "campaign sensitivity: 3 groups by varied (95 % Wilson intervals)"
    assert lines[1].split() == ["varied", "cases", "converged", "rate", "ci95", "rate_feasible",
                                "settle_median"]
    assert [ln.split()[:3] for ln in lines[2:]] == [["R_1", "2", "1"], ["R_theta", "5", "5"],
                                                   ["lam", "5", "5"]]
    assert lines[2].split()[3] == "0.500"
    # every group must reach --min-rate: R_1 (1/2) fails it
    p = cli("results", "summary", d, "--by", "varied", "--min-rate", "0.9", rc=1)
    assert "group {'varied': 'R_1'}: rate 0.500 < --min-rate 0.9" in p.stderr
    p = cli("results", "summary", d, "--by", "R_1,nope", rc=2)
    assert p.stderr.count("\n") == 1 and "--by='nope'" in p.stderr
    assert "varied_value" in p.stderr and "converged" in p.stderr
    # the whole-campaign summary is unchanged
    s = last_json(cli("results", "summary", d, "--json").stdout)
    assert s == json.loads(json.dumps(sens.summary()))


# --- ecdf and tornado on the real campaign; the CLI ---------------------------------------------
def _ecdf_steps(line):
    """(unique x, F(x)) of a matplotlib ``ecdf`` line: its sorted data after the leading point,
    F at the last occurrence of each value."""
    x, y = np.asarray(line.get_xdata())[1:], np.asarray(line.get_ydata())[1:]
    u, last = np.unique(x[::-1], return_index=True)
    return u, y[::-1][last]


def test_ecdf_figure_lines_are_scipy_ecdfs(sens):
    cases = sens.cases
    fig = F.ecdf_figure(sens)
    ax0, ax1 = fig.axes[:2]
    assert len(ax0.lines) == len(ax1.lines) == 1        # one controller
    F.pyplot().close(fig)
    fig = F.ecdf_figure(sens, ["varied"])
    ax0, ax1 = fig.axes[:2]
    groups = list(cases.groupby("varied", sort=True))
    assert len(ax0.lines) == len(ax1.lines) == len(groups) == 3
    for (name, sub), l0, l1 in zip(groups, ax0.lines, ax1.lines, strict=True):
        settle = sub.loc[sub["converged"], "settle_step"].to_numpy(float)
        err = sub["final_abs_error_N"].to_numpy(float)
        for line, data in ((l0, settle), (l1, err)):
            ref = scipy.stats.ecdf(data).cdf
            x, f = _ecdf_steps(line)
            # both k / n of integer counts: one correctly rounded division each, so exact
            assert np.array_equal(x, ref.quantiles) and np.array_equal(f, ref.probabilities)
        assert l0.get_label().startswith(f"varied={name} (")
    assert ax1.get_xscale() == "log"
    F.pyplot().close(fig)
    F.pyplot().close(F.ecdf_figure(sens, ["final_abs_error_N"]))          # 12 groups are fine
    with pytest.raises(BadInput) as e:                                  # 180 are not
        F.ecdf_figure(Synthetic(_grid_cases(AXES2, 30), sens.spec), ["alpha"])
    assert e.value.field == "--by"


def test_tornado_table_and_figure(sens):
    cases = sens.cases
    t = F.tornado_table(cases)
    assert list(t.index) == ["R_theta", "lam", "R_1"]        # sweep order
    for name, sub in cases.groupby("varied"):
        rate = sub.groupby("varied_value")["converged"].mean()
        settle = sub[sub["converged"]].groupby("varied_value")["settle_step"].median()
        assert t.loc[name, "n_values"] == len(rate)
        assert (t.loc[name, "rate_lo"], t.loc[name, "rate_hi"]) == (rate.min(), rate.max())
        assert t.loc[name, "rate_lo_at"] == rate.idxmin()
        assert (t.loc[name, "settle_lo"], t.loc[name, "settle_hi"]) == (settle.min(),
                                                                        settle.max())
    assert t.loc["R_1", "rate_range"] == 1.0 and t.loc["R_1", "rate_lo_at"] == 0.01
    fig = F.tornado_figure(sens)
    for ax, m in zip(fig.axes[:2], ("rate", "settle"), strict=True):
        bars = ax.patches
        order = t.sort_values(f"{m}_range", kind="stable")       # widest on top (largest y)
        assert [b.get_width() for b in bars] == order[f"{m}_range"].tolist()
        assert [b.get_x() for b in bars] == order[f"{m}_lo"].tolist()
        assert [x.get_text() for x in ax.get_yticklabels()] == list(order.index)
    F.pyplot().close(fig)
    with pytest.raises(BadInput) as e:
        F.tornado_figure(Synthetic(_grid_cases(AXES2, 2), _grid_spec(AXES2, 2)))
    assert e.value.field == "--kind" and "sweep" in e.value.allowed


def test_plot_cli(sens, tmp_path):
    d = str(sens.root)
    for kind, extra in (("ecdf", []), ("ecdf", ["--by", "varied"]), ("tornado", [])):
        out = tmp_path / f"{kind}-{len(extra)}.png"
        p = cli("plot", d, "--kind", kind, "--out", str(out), "--json", *extra)
        assert last_json(p.stdout)["figures"] == [str(out)]
        assert out.read_bytes()[:8] == PNG
    p = cli("plot", d, "--kind", "heatmap", rc=2)           # not a grid
    assert p.stderr.count("\n") == 1 and "--kind='heatmap'" in p.stderr and "grid" in p.stderr
    p = cli("plot", d, "--kind", "tornado", "--by", "varied", rc=2)
    assert "--by=" in p.stderr and "heatmap or ecdf" in p.stderr
    p = cli("plot", d, "--kind", "ecdf", "--by", "nope", rc=2)
    assert "--by='nope'" in p.stderr and "varied" in p.stderr
    assert not (sens.root / "figures").exists()                   # --out was honoured
    assert F.kinds_for(sens) == ["sensitivity"]                   # auto unchanged


def test_grid_campaign_directory_cli(tmp_path):
    """A synthetic grid case table stored as a campaign directory (the grid contract's spec in
    the manifest): heatmap through auto and --kind, summary --by the axes."""
    draws = 4
    df = _grid_cases(AXES2, draws)
    spec = _grid_spec(AXES2, draws)
    st = Store(tmp_path / "grid")
    st.create(spec, None, "")
    st.write_chunk(0, df)
    c = load(st.root)
    ds = c.to_xarray()
    assert ds["converged"].dims == ("R_1", "controller", "draw")
    p = cli("plot", str(st.root), "--json")
    js = last_json(p.stdout)
    assert js["kinds"][-1] == "heatmap"
    assert all(Path(f).read_bytes()[:8] == PNG for f in js["figures"])
    p = cli("plot", str(st.root), "--kind", "heatmap", "--by", "controller,R_1",
             "--out", str(tmp_path / "h.png"))
    assert (tmp_path / "h.png").read_bytes()[:8] == PNG
    p = cli("results", "summary", str(st.root), "--by", "R_1,controller", "--json")
    groups = json.loads(p.stdout.strip().splitlines()[-1])
    _check_groups(groups, df, ["R_1", "controller"])
    rate = ds["converged"].mean("draw")
    for g in groups:
        assert g["rate"] == float(rate.sel(R_1=g["group"]["R_1"],
                                           controller=g["group"]["controller"]))


def test_real_grid_campaign(tmp_path):
    """A real tiny grid (R_1 x R_2, 2 x 3 cells x 4 draws, 60 steps) run by the grid engine:
    the dataset against the case table, and the CLI's heat map and grouped summary. Skipped
    where grid campaigns (docs/studies.md §1: the grid-r1-r2 built-in) are not in this
    checkout."""
    if "grid-r1-r2" not in S.builtin_names():
        pytest.skip("no grid campaigns in this checkout (the grid-r1-r2 built-in)")
    c = run("grid-r1-r2", out=tmp_path / "g", progress=False, steps=STEPS, histories="none",
            convergence={"window": 10}, **{"grid.draws": 4, "grid.params.R_1": [0.01, 1.0],
                                           "grid.params.R_2": [0.01, 1.0, 100.0]})
    cases = c.cases
    ds = c.to_xarray()
    assert dict(ds["converged"].sizes) == {"R_1": 2, "R_2": 3, "draw": 4}
    for row in cases.itertuples(index=False):
        at = ds.sel(R_1=row.R_1, R_2=row.R_2, draw=row.draw)
        assert int(at["case_id"]) == row.case_id and bool(at["converged"]) == row.converged
        assert at["settle_step"].item() == row.settle_step
    rate = ds["converged"].mean("draw").to_series()
    want = cases.groupby(["R_1", "R_2"])["converged"].mean()
    assert np.array_equal(rate.to_numpy(), want.reindex(rate.index).to_numpy())
    assert F.kinds_for(c)[-1] == "heatmap"
    out = tmp_path / "heat.png"
    cli("plot", str(c.root), "--kind", "heatmap", "--out", str(out))
    assert out.read_bytes()[:8] == PNG
    p = cli("results", "summary", str(c.root), "--by", "R_1,R_2", "--json")
    _check_groups(json.loads(p.stdout.strip().splitlines()[-1]), cases, ["R_1", "R_2"])
