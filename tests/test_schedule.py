"""The 32-number gain schedule ``pi-table`` and its design-point tuning (issue 23 item 2,
docs/tuning.md §7), each against an independent computation:

- the table's bilinear gains against SciPy's ``RegularGridInterpolator`` on the same knots, at
  random points inside and outside the table (held at the edge): the same arithmetic in
  another order, so 1e-12 relative;
- its defaults are ``pi-scheduled``'s gains at the knots (that controller's own slope
  interpolation in JAX: 1e-12);
- the batched loop against the reference loop (``sfrj.reference``: the law written out in NumPy,
  the gains from SciPy) in tests/test_reference.py;
- the design point's linear step response (:func:`sfrj.control.tuning.linear_step_iae`, a Python
  recursion) against ``scipy.signal.dlsim`` of the same closed loop written as a state-space
  model (1e-12 relative: one is a sum of the other's terms); the design's gains are a local
  minimum of it, and the same loop gains at every knot (the linear models differ in their
  slope only, which the loop gains absorb);
- the gradient of the objective in reverse mode (more than 4 parameters) against central
  differences, on 8 draws x 120 steps of the schedule ensemble, each component within 1e-5 of
  the gradient's norm with h = 1e-5: the differences converge to it as h^2 (measured, relative
  to each component: 5e-4, 5e-6, 5e-8 at h = 1e-4, 1e-5, 1e-6 for the integral gain whose
  knots the trajectories cross, where the smoothed |.| of the objective curves sharply;
  round-off ~1e-11), and the next point, made from the gradient, reuses the compiled program;
- ``sfrj tune``'s wall-time budget stops every method, and a clip with reverse mode is refused
  before any work.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from campaigns import specs as specmod
from campaigns.core.errors import BadInput
from campaigns.studies import tuner as tune
from sfrj.control import PRESETS, baselines
from sfrj.control import tuning as ctuning

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "schedule-ensemble.toml"


def test_table_gains_are_scipys_bilinear_interpolation():
    from sfrj.reference import reference_table_gains

    rng = np.random.default_rng(3)
    # a table whose knots differ everywhere (not the defaults' product form)
    names = baselines.table_names("kp") + baselines.table_names("ki")
    cfg = dataclasses.replace(PRESETS["pi-table"],
                              **{n: -float(rng.uniform(0.01, 0.2)) for n in names})
    h = rng.uniform(20_000.0, 39_000.0, 40)   # beyond the knots (23-36 km) on both sides
    m = rng.uniform(2.6, 3.8, 40)
    kp, ki = baselines.table_gains(h, m, cfg)
    for i in range(h.size):
        rp, ri = reference_table_gains(h[i], m[i], cfg)
        assert float(kp[i]) == pytest.approx(rp, rel=1e-12)
        assert float(ki[i]) == pytest.approx(ri, rel=1e-12)


def test_defaults_are_the_analytic_schedule_at_the_knots():
    tab, sch = PRESETS["pi-table"], PRESETS["pi-scheduled"]
    H, M = np.meshgrid(baselines.TABLE_ALTITUDES_M, baselines.TABLE_MACHS, indexing="ij")
    kp, ki = baselines.table_gains(H.ravel(), M.ravel(), tab)
    s = np.asarray(baselines.scheduled_slope(H.ravel(), M.ravel(), sch))
    np.testing.assert_allclose(np.asarray(kp), sch.lp / s, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(ki), sch.li / s, rtol=1e-12)
    assert set(type(tab).tunable) == set(baselines.table_names("kp") + baselines.table_names("ki"))
    assert len(type(tab).tunable) == 32


def _dlsim_iae(c_p, c_i, tau_a_s, d, dt, n):
    """The same closed loop as a discrete state-space model, simulated by SciPy: states x (the
    cowl, loop-gain units), I (the integrator) and the d delayed commands."""
    from scipy.signal import dlsim

    b = -math.expm1(-dt / tau_a_s) if tau_a_s > 0 else 1.0
    # u_k = c_p e + I + c_i e with e = r - x: u = (c_p + c_i)(r - x) + I
    nx = 2 + d
    A, B = np.zeros((nx, nx)), np.zeros((nx, 1))
    g = c_p + c_i

    def u_row():  # u_k as a row over the states, and its r coefficient
        row = np.zeros(nx)
        row[0], row[1] = -g, 1.0
        return row, g

    ur, ug = u_row()
    # the input that reaches the cowl: u_{k-d} (the oldest buffered command), or u_k
    if d == 0:
        A[0] = (1 - b) * np.eye(nx)[0] + b * ur
        B[0, 0] = b * ug
    else:
        A[0, 0], A[0, 2] = 1 - b, b
        for j in range(2, nx - 1):  # the buffer shifts: slot j <- slot j + 1
            A[j, j + 1] = 1.0
        A[nx - 1], B[nx - 1, 0] = ur, ug
    A[1, 0], A[1, 1], B[1, 0] = -c_i, 1.0, c_i  # I += c_i (r - x)
    C = np.zeros((1, nx))
    C[0, 0] = 1.0
    _, y, _ = dlsim((A, B, C, np.zeros((1, 1)), dt), np.ones(n))
    return float(np.sum(np.abs(1.0 - y[:, 0])) * dt)


@pytest.mark.parametrize(("tau", "d"), [(0.0, 0), (0.1, 1), (0.2, 3)])
def test_linear_step_response_against_scipy(tau, d):
    for c_p, c_i in ((0.25, 0.33), (0.6, 0.2)):
        ours = ctuning.linear_step_iae(c_p, c_i, tau, d, 0.05, n_steps=300)
        assert ours == pytest.approx(_dlsim_iae(c_p, c_i, tau, d, 0.05, 300), rel=1e-12)
    assert ctuning.linear_step_iae(5.0, 5.0, 0.2, 3, 0.05) == math.inf  # a diverging loop


def test_design_point_table_is_a_local_minimum_with_one_loop_gain(table):
    dp = ctuning.design_point_table(table, 0.1, 1, 0.05, baselines.TABLE_ALTITUDES_M[:2],
                                    baselines.TABLE_MACHS[:2])
    gains = np.array(dp["loop_gains"]).reshape(-1, 2)
    np.testing.assert_allclose(gains, np.broadcast_to(gains[0], gains.shape), rtol=1e-9)
    # (the slope drops out of the loop gains)
    s = np.array(dp["slopes"])
    assert np.all(s < 0)
    assert dp["kp_01"] * s[0, 1] == pytest.approx(gains[0, 0], rel=1e-12)
    best = ctuning.linear_step_iae(*gains[0], 0.1, 1, 0.05)
    for f in (0.97, 1.03):
        assert ctuning.linear_step_iae(gains[0, 0] * f, gains[0, 1], 0.1, 1, 0.05) > best
        assert ctuning.linear_step_iae(gains[0, 0], gains[0, 1] * f, 0.1, 1, 0.05) > best


SMALL = {"cases": 8, "steps": 120, "convergence.window": 20,
         "commands.segment_steps": [60, 60]}
FIVE = ["kp_11", "kp_12", "ki_11", "ki_12", "kp_21"]  # more than FORWARD_MAX: reverse mode


def test_reverse_mode_gradient_of_the_schedule_matches_central_differences():
    spec = specmod.load(str(SPEC), {**SMALL, "controller": "pi-table"})
    prob = tune.Problem(spec, "pi-table", tune.parameters("pi-table", FIVE), {"iae": 1.0})
    assert prob.mode == "reverse"
    z = prob.z0
    v, _, g, _ = prob.value_and_grad(z)
    h = 1e-5
    scale = float(np.linalg.norm(np.asarray(g)))
    for i in range(prob.n_params):
        e = np.zeros(prob.n_params)
        e[i] = h
        fd = (float(prob.value(z + e)[0]) - float(prob.value(z - e)[0])) / (2 * h)
        assert abs(float(g[i]) - fd) <= 1e-5 * scale, (i, float(g[i]), fd)
    assert np.count_nonzero(np.asarray(g)) >= 3  # the knots these trajectories pass move it
    # a point made from the gradient (replicated over the loop's two devices, as Adam's next
    # point is) runs the same compiled program: no second compilation inside a budget
    import jax.numpy as jnp

    fn = tune._jitted()["reverse"]
    n = fn._cache_size()
    prob.value_and_grad(jnp.clip(z - 0.01 * g, 0.0, 1.0))
    assert fn._cache_size() == n


def test_budget_stops_every_method_and_reverse_mode_refuses_a_clip():
    spec = specmod.load(str(SPEC), {**SMALL, "controller": "pi-table"})
    with pytest.raises(BadInput, match="--clip"):
        tune.tune(spec, "pi-table", params=FIVE, methods=("gradient",), clip=10.0)
    with pytest.raises(BadInput, match="--budget-s"):
        tune.tune(spec, "pi-table", params=FIVE, methods=("cmaes",), budget_s=0.0)
    s = tune.tune(spec, "pi-table", params=FIVE, methods=("gradient", "cmaes", "tpe"),
                  iterations=1000, budget_s=1e-6)
    for method in ("gradient", "cmaes", "tpe"):
        assert s["methods"][method]["evaluations"] == 1, method  # the first runs, no more
    assert s["budget_s"] == 1e-6 and s["gradient_clip"] == 0.0  # reverse: the exact gradient
    assert "first_gradient" in s["timing_s"]
