"""Figures on synthetic campaigns (no engine): every kind renders a PNG; the picker fits."""

import numpy as np
import pandas as pd
import pytest

from campaigns import spec as S
from campaigns.api import load
from campaigns.errors import BadInput
from campaigns.figures import kinds_for, render
from campaigns.runner import resolve_chunk
from campaigns.store import Store

PNG = b"\x89PNG\r\n\x1a\n"
STEPS = 20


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


def test_step_campaign_history_figure(tmp_path):
    c = _campaign(tmp_path, "double-step", {"cases": 1, "commands.segment_steps": [10, 10]})
    assert kinds_for(c) == ["history"]
    p = render(c, "history", tmp_path / "f" / "h.png")
    assert p.read_bytes()[:8] == PNG
    with pytest.raises(BadInput):
        render(c, "history", tmp_path / "x.png", case_id=99)
    with pytest.raises(BadInput):
        render(c, "sensitivity", tmp_path / "x.png")


def test_sensitivity_grid(tmp_path):
    c = _campaign(tmp_path, "sensitivity", {"cases": 20, "chunk": 8}, extra=_sweep_cols)
    assert kinds_for(c) == ["sensitivity"]
    assert render(c, "sensitivity", tmp_path / "s.png").read_bytes()[:8] == PNG


def test_mc_scatter_and_histories(tmp_path):
    c = _campaign(tmp_path, "mc-alpha-eta", {"cases": 12, "chunk": 5})
    assert kinds_for(c) == ["scatter", "histories"]
    for k in ("scatter", "histories"):
        assert render(c, k, tmp_path / f"{k}.png").read_bytes()[:8] == PNG


def test_altitude_scatter_and_normalized_histories(tmp_path):
    c = _campaign(tmp_path, "mc-altitude-thrust", {"cases": 9, "chunk": 9})
    assert kinds_for(c) == ["scatter", "histories"]
    for k in ("scatter", "histories"):
        assert render(c, k, tmp_path / f"{k}.png").read_bytes()[:8] == PNG


def test_without_histories(tmp_path):
    c = _campaign(tmp_path, "mc-alpha-eta", {"cases": 4, "histories": "none"})
    assert kinds_for(c) == ["scatter"]
    with pytest.raises(BadInput):
        render(c, "histories", tmp_path / "x.png")
