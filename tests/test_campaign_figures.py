"""Figures on synthetic campaigns (no engine): every kind renders a PNG; the picker fits.

Each kind is checked twice over: the figure object holds every curve and point it should (axes,
lines and scatter points counted from the campaign's cases), the data visibly changes the drawing
(drawn again without its lines and markers, enough pixels differ), and the PNG that ``render``
writes is that very drawing, pixel for pixel.
"""

import io

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from campaigns import specs as S
from campaigns.api import load
from campaigns.core.errors import BadInput
from campaigns.execution.runner import resolve_chunk
from campaigns.results import figures as F
from campaigns.results.figures import kinds_for, render
from campaigns.results.store import Store

PNG = b"\x89PNG\r\n\x1a\n"
STEPS = 20
DPI = 120  # render's
#: the least fraction of a figure's pixels its data must change: the figures here change 0.7-3 %
#: (the altitude scatter, with its reachable band, 63 %); curves that draw nothing visible
#: (empty, NaN, off the axes) change none
MIN_DATA_INK = 5e-4
FIGURE = {"history": F.history_figure, "sensitivity": F.sensitivity_figure,
          "scatter": F.scatter_figure, "histories": F.histories_figure}


def _history(ids, commands):
    rows = []
    for cid, cmd in zip(ids, commands, strict=True):
        k = np.arange(STEPS)
        r = np.repeat(cmd, STEPS // len(cmd))
        y = r * (1 - 0.2 * np.exp(-k / 3.0))
        d = {"case_id": np.full(STEPS, cid, np.int64), "k": k, "t_s": k * 0.05,
             "command_N": r, "thrust_N": y, "u": -np.exp(-k / 5.0), "z": (y - r) / 100,
             "gain_accepted": k > 2}
        for i in range(3):
            for j in range(4):
                d[f"Theta_{i}_{j}"] = np.tanh(k / (5.0 + i + j))
        for j in range(4):
            d[f"K_{j}"] = -0.1 * j * np.ones(STEPS)
        rows.append(pd.DataFrame(d))
    return pd.concat(rows, ignore_index=True)


def _campaign(tmp_path, name, overrides, extra=None):
    spec = S.load(name, {"steps": STEPS, "convergence.window": 4, **overrides})
    spec = resolve_chunk(spec, tmp_path / name)  # what the runner does before creating a store
    ids = list(range(spec["cases"]))
    rng = np.random.default_rng(0)
    ncmd = len(spec["commands"]["segment_steps"])
    commands = [list(rng.uniform(60, 140, ncmd)) if spec["commands"]["rule"] != "fixed"
                else spec["commands"]["values_N"] for _ in ids]
    conv = [i % 3 != 0 for i in ids]
    cases = pd.DataFrame({
        "case_id": np.array(ids, np.int64), "controller": "dmac",
        "alpha": rng.normal(4.44e-7, 4e-8, len(ids)), "eta_c": rng.normal(0.75, 0.05, len(ids)),
        "altitude_m": rng.uniform(23e3, 36e3, len(ids)), "commands_N": commands,
        "converged": conv, "status": ["converged" if c else "not_converged" for c in conv],
        "feasible": [i % 5 != 0 for i in ids], "settle_step": np.zeros(len(ids), np.int64),
        "segment_converged": [[c] * ncmd for c in conv],
        "max_abs_error_late_N": rng.uniform(0.01, 5, len(ids)),
        "thrust_min_N": np.full(len(ids), 50.0), "thrust_max_N": np.full(len(ids), 150.0),
        **(extra(spec, ids) if extra else {})})
    st = Store(tmp_path / name)
    st.create(spec, None, "")
    for i in range(S.n_chunks(spec)):
        sel = list(S.chunk_case_ids(spec, i))
        st.write_chunk(i, cases.iloc[sel].reset_index(drop=True),
                       _history(sel, [commands[j] for j in sel]))
    return load(st.root)


def _sweep_cols(spec, ids):
    pts = S.sweep_points(spec)
    return {"varied": [pts[i % len(pts)][0] for i in ids],
            "varied_value": [pts[i % len(pts)][1] for i in ids]}


def _pixels(fig) -> np.ndarray:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    buf.seek(0)
    return mpimg.imread(buf, format="png")


def _figure(c, kind, path, **kw):
    """``render(c, kind, path)``, checked against the figure object it draws: returns that
    object (to count its artists) after checking that the PNG is its drawing, pixel for pixel,
    and that its lines and markers change at least :data:`MIN_DATA_INK` of the pixels."""
    p = render(c, kind, path, **kw)
    assert p == path and p.read_bytes()[:8] == PNG
    png = mpimg.imread(p)
    fig = FIGURE[kind](c, **kw)
    drawn = _pixels(fig)
    w, h = fig.get_size_inches() * DPI
    assert png.shape == drawn.shape == (round(h), round(w), 4)
    np.testing.assert_array_equal(png, drawn)
    bare = FIGURE[kind](c, **kw)  # the same figure without its data (axes limits kept)
    for ax in bare.axes:
        ax.set_xlim(ax.get_xlim())
        ax.set_ylim(ax.get_ylim())
        for a in [*ax.lines, *ax.collections]:
            a.remove()
    ink = float(np.any(drawn != _pixels(bare), axis=-1).mean())
    plt.close(bare)
    assert ink >= MIN_DATA_INK, (kind, ink)
    return fig


def _lines(ax) -> int:
    return len(ax.lines)


def _points(ax) -> list[int]:
    """Points per scatter collection of ``ax`` (a fill_between band counts as one)."""
    return [len(col.get_offsets()) for col in ax.collections]


def test_step_campaign_history_figure(tmp_path):
    c = _campaign(tmp_path, "double-step", {"cases": 1, "commands.segment_steps": [10, 10]})
    assert kinds_for(c) == ["history"]
    fig = _figure(c, "history", tmp_path / "f" / "h.png")
    # command + thrust; u; |z|; the 12 Theta entries
    assert [_lines(ax) for ax in fig.axes] == [2, 1, 1, 12]
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["command", "thrust"]
    assert all(np.isfinite(ln.get_ydata()).all() and len(ln.get_ydata()) == STEPS
               for ax in fig.axes for ln in ax.lines)
    plt.close(fig)
    with pytest.raises(BadInput):
        render(c, "history", tmp_path / "x.png", case_id=99)
    with pytest.raises(BadInput):
        render(c, "sensitivity", tmp_path / "x.png")


def test_sensitivity_grid(tmp_path):
    c = _campaign(tmp_path, "sensitivity", {"cases": 20, "chunk": 8}, extra=_sweep_cols)
    assert kinds_for(c) == ["sensitivity"]
    fig = _figure(c, "sensitivity", tmp_path / "s.png")
    names = list(dict.fromkeys(c.cases["varied"]))
    assert [ax.get_title() for ax in fig.axes if ax.get_visible()] == names and len(names) == 4
    for ax, name in zip(fig.axes, names, strict=False):
        # one thrust curve per swept value, and the command
        assert _lines(ax) == (c.cases["varied"] == name).sum() + 1 == 6, name
    plt.close(fig)


def test_mc_scatter_and_histories(tmp_path):
    c = _campaign(tmp_path, "mc-alpha-eta", {"cases": 12, "chunk": 5})
    assert kinds_for(c) == ["scatter", "histories"]
    ok, feas = c.cases["converged"], c.cases["feasible"]
    fig = _figure(c, "scatter", tmp_path / "scatter.png")
    # converged, not converged, outside the reachable range: one point per case
    assert _points(fig.axes[0]) == [ok.sum(), (~ok).sum(), (~feas).sum()] == [8, 4, 3]
    plt.close(fig)
    fig = _figure(c, "histories", tmp_path / "histories.png")
    assert _lines(fig.axes[0]) == ok.sum() + 1       # a thrust curve per converged case + command
    plt.close(fig)


def test_altitude_scatter_and_normalized_histories(tmp_path):
    c = _campaign(tmp_path, "mc-altitude-staircase", {"cases": 9, "chunk": 9})
    assert kinds_for(c) == ["scatter", "histories"]
    seg = np.concatenate(c.cases["segment_converged"].map(list).to_list()).astype(bool)
    fig = _figure(c, "scatter", tmp_path / "scatter.png")
    # the reachable band; one point per command segment, converged or not
    assert _points(fig.axes[0]) == [1, seg.sum(), (~seg).sum()] and seg.size == 9 * 5
    plt.close(fig)
    fig = _figure(c, "histories", tmp_path / "histories.png")
    # thrust / command per converged case, and the line at 1
    assert _lines(fig.axes[0]) == c.cases["converged"].sum() + 1 == 7
    plt.close(fig)


def test_without_histories(tmp_path):
    c = _campaign(tmp_path, "mc-alpha-eta", {"cases": 4, "histories": "none"})
    assert kinds_for(c) == ["scatter"]
    fig = _figure(c, "scatter", tmp_path / "scatter.png")
    assert sum(_points(fig.axes[0])[:2]) == 4
    plt.close(fig)
    with pytest.raises(BadInput):
        render(c, "histories", tmp_path / "x.png")
