"""The normalization bounds' model as a study variable (``effects.bounds_model``,
docs/dynamics.md §4.1): the slow twin of each reading is the envelope computed directly from
``plant.solve`` at the four cowl-travel x burn corners with that model's alpha and eta_c (the
same arithmetic: 1e-12 relative), and the nominal model given explicitly is bitwise today's run.
"""

from __future__ import annotations

import jax
import numpy as np
import pandas as pd
import pytest

import campaigns
from campaigns import specs as specmod
from campaigns.core.errors import BadInput
from sfrj.physics import params as P
from sfrj.physics import plant

SMALL = dict(cases=6, steps=80, histories="none", convergence={"window": 20}, progress=False)
COLS = [f"bound_{s}_{n}" for s in ("lo", "hi") for n in ("p_t4_Pa", "X_CO", "thrust_N")]


def _direct_bounds(alpha, eta_c, table):
    """[n, 3] lo and hi of (p_t4, X_CO, thrust) over the corners, at 30 km, Mach 3.25."""
    pr = P.make_params(np.full(len(alpha), 30e3), P.MACH_0, np.asarray(alpha), np.asarray(eta_c))
    pr = jax.tree_util.tree_map(lambda a: a[:, None], pr)
    r0 = np.array([P.R0_MIN, P.R0_MIN, P.R0_MAX, P.R0_MAX])[None, :]
    r3 = np.array([P.R3_INITIAL, P.R3_MAX, P.R3_INITIAL, P.R3_MAX])[None, :]
    o = jax.jit(lambda p: plant.solve(p, r0, r3, table))(pr)
    y = np.stack([np.asarray(o.p_t4), np.asarray(o.X_CO), np.asarray(o.thrust)], axis=-1)
    return y.min(axis=1), y.max(axis=1)


def test_nominal_model_given_is_todays_run_bitwise(tmp_path):
    """The nominal model given explicitly runs bitwise like today's: which is why such a spec
    is refused as inert (docs/contracts.md §4.3; the rule's evidence, run past the check)."""
    from campaigns.core.errors import Inert
    from campaigns.execution.pipeline import run_cases

    raw = {"effects": {"bounds_model": "model"},
           "params": {"model_alpha": P.ALPHA_NOMINAL, "model_eta_c": P.ETA_C_NOMINAL}}
    with pytest.raises(Inert) as e:
        campaigns.run("mc-alpha-eta", out=tmp_path / "b", **raw, **SMALL)
    assert e.value.field == "effects.bounds_model"
    small = {"cases": 6, "steps": 80, "histories": "none", "convergence.window": 20}
    base = specmod.load("mc-alpha-eta", small)
    given = specmod.resolve(specmod.apply_overrides(specmod.load_raw("mc-alpha-eta"), {
        **small, "effects.bounds_model": "model", "params.model_alpha": P.ALPHA_NOMINAL,
        "params.model_eta_c": P.ETA_C_NOMINAL}), check_inert=False)
    a, _ = run_cases(base, range(6))
    b, _ = run_cases(given, range(6))
    cols = [c for c in a.columns]
    pd.testing.assert_frame_equal(b[cols], a[cols], check_exact=True)


@pytest.mark.parametrize("reading", ["true", "model"])
def test_bounds_come_from_the_model(tmp_path, table, reading):
    extra = {"params": {"model_alpha": 3.0e-7, "model_eta_c": 0.7}} if reading == "model" else {}
    # dmac-paper normalizes by the envelope itself (dmac centres its bounds on y0 instead), so
    # its recorded bounds are the envelope
    c = campaigns.run("mc-alpha-eta", out=tmp_path / reading, controller="dmac-paper",
                      effects={"bounds_model": reading}, **extra, **SMALL)
    cs = c.cases
    if reading == "true":
        alpha, eta = cs["alpha"].to_numpy(), cs["eta_c"].to_numpy()
    else:
        alpha, eta = np.full(len(cs), 3.0e-7), np.full(len(cs), 0.7)
    lo, hi = _direct_bounds(alpha, eta, table)
    np.testing.assert_allclose(cs[COLS[:3]].to_numpy(), lo, rtol=1e-12)
    np.testing.assert_allclose(cs[COLS[3:]].to_numpy(), hi, rtol=1e-12)
    # and they differ from the nominal model's (the reading matters)
    nlo, _ = _direct_bounds(np.full(len(cs), P.ALPHA_NOMINAL), np.full(len(cs), P.ETA_C_NOMINAL),
                            table)
    assert np.abs(cs["bound_lo_thrust_N"].to_numpy() - nlo[:, 2]).max() > 1e-3


def test_bad_bounds_model_input():
    with pytest.raises(BadInput) as exc:
        specmod.load("mc-alpha-eta", {"effects.bounds_model": "oracle"})
    assert exc.value.field == "effects.bounds_model"
    with pytest.raises(BadInput) as exc:
        specmod.load("mc-alpha-eta", {"params.model_alpha": 3e-7})
    assert exc.value.field == "params.model_alpha" and "bounds_model" in exc.value.allowed
    with pytest.raises(BadInput) as exc:
        specmod.load("mc-alpha-eta", {"effects.bounds_model": "model", "params.model_eta_c": 2.0})
    assert exc.value.field == "params.model_eta_c"
    # an [effects] table without bounds_model resolves as before (the key is recorded only
    # where given)
    assert "bounds_model" not in specmod.load("actuator-lag")["effects"]
