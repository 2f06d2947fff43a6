"""The incremental (velocity-form) DMAC (sfrj/control/dmac_incr.py, docs/controller.md §13)
against its slow twins.

1. The batched loop against :func:`sfrj.reference.simulate_reference` (case by case, the RLS on
   increments written out in NumPy, SciPy DARE gains with an eigenvalue test of the augmented
   closed loop, the velocity-form law), 4 cases x 80 steps with a command step, for the
   bias-free preset, the affine preset and an affine model whose constant has its own
   forgetting. The two gain solvers agree to ~1e-12 per step (tests/test_control.py) and the
   reference's RLS is an algebraically equal form (inflate, then update) of the recursion, so
   the loops differ by rounding only: observed thrust <= 5e-15 relative, u <= 9e-14 and
   K <= 3e-13 absolute. Tolerances (thrust 1e-10 relative, u and K 1e-9 relative + 1e-11
   absolute) leave about three decades for other CPUs and XLA versions; the accept/reject
   decisions must be identical.
2. The RLS on increments against the batch weighted least-squares minimizer on the same
   regressors, rebuilt from the loop's histories: observed <= 1.4e-13 relative in Theta, with
   information matrices of condition number <= 2e3; tolerance 1e-10 (rounding grows with that
   condition number and the 80 recursions).
3. The per-parameter-forgetting RLS with every factor equal against the ordinary recursion
   (1e-12: the same algebra in another order, on well-conditioned random P).
"""

import numpy as np
import pytest

from sfrj import control, loop
from sfrj.control import dmac_incr
from sfrj.control.base import N_XI
from sfrj.reference import simulate_reference

STEPS = 80


CONFIGS = {
    "dmac-incr": control.PRESETS["dmac-incr"],
    "dmac-incr-affine": control.PRESETS["dmac-incr-affine"],
    "affine, lam_c = 0.99": dmac_incr.Config(error_weight=30.0, affine=True, lam_c=0.99),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_batched_loop_equals_the_reference_loop(table, cases, name):
    cfg = loop.LoopConfig(n_steps=STEPS, controller=CONFIGS[name])
    fast, _ = loop.simulate(cases, cfg, table)
    ref = simulate_reference(cases, cfg, table)
    np.testing.assert_array_equal(np.asarray(fast.gain_accepted), ref.gain_accepted)
    np.testing.assert_allclose(np.asarray(fast.thrust), ref.thrust, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(fast.u), ref.u, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(fast.K), ref.K, rtol=1e-9, atol=1e-11)
    # the model learns: gains are accepted after the start-up, and the step is tracked where
    # 105 N is reachable (30 and 31 km; at 28 km the cowl cannot go low enough, at 33 km high)
    assert ref.gain_accepted[:, 10:].mean() > 0.9
    assert np.all(np.abs(ref.thrust[1:3, -5:] - 105.0) < 1.05)


@pytest.mark.parametrize("affine", [False, True])
def test_increment_rls_equals_batch_least_squares(table, cases, affine):
    ccfg = dmac_incr.Config(error_weight=30.0, affine=affine)
    hist, summ = loop.simulate(cases, loop.LoopConfig(n_steps=STEPS, controller=ccfg), table)
    s, lam, R_theta = ccfg.increment_scale, 0.999, 1e2
    for i in range(cases.command.shape[0]):
        lo, hi = np.asarray(summ.bounds_lo[i]), np.asarray(summ.bounds_hi[i])
        y = np.stack([np.asarray(hist.p_t4[i]), np.asarray(hist.X_CO[i]),
                      np.asarray(hist.thrust[i])], axis=1)
        xi = 2.0 * (y - lo) / (hi - lo) - 1.0
        dxi = np.vstack([np.zeros((1, N_XI)), np.diff(xi, axis=0)])  # dxi_0 = 0
        u = np.asarray(hist.u[i])
        du = np.diff(np.concatenate([[0.0], u]))  # du_k = u_k - u_{k-1}, u_{-1} = 0
        # update at step k >= 2: regressor s [dxi_{k-1}; du_{k-1} (; 1)], target s dxi_k
        ks = np.arange(2, STEPS)
        phi = np.column_stack([s * dxi[ks - 1], s * du[ks - 1]]
                              + ([np.ones(len(ks))] if affine else []))
        tgt = s * dxi[ks]
        for last in (20, STEPS - 1):
            m = ks <= last
            w = lam ** (last - ks[m])
            info = lam ** m.sum() * R_theta * np.eye(phi.shape[1]) + (phi[m].T * w) @ phi[m]
            theta = np.linalg.solve(info, (phi[m].T * w) @ tgt[m]).T
            got = np.asarray(hist.Theta[i, last])
            assert np.linalg.norm(got - theta) <= 1e-10 * np.linalg.norm(theta), (i, last)


def test_multi_forgetting_with_equal_factors_is_the_ordinary_rls():
    rng = np.random.default_rng(3)
    for _ in range(20):
        Theta = rng.normal(size=(N_XI, 5))
        M = rng.normal(size=(5, 5))
        P = M @ M.T + 0.1 * np.eye(5)
        phi, xi = rng.normal(size=5), rng.normal(size=N_XI)
        a = control.rls_update(Theta, P, phi, xi, 0.995)
        b = dmac_incr.rls_update_multi(Theta, P, phi, xi, np.full(5, 0.995))
        np.testing.assert_allclose(np.asarray(b.Theta), np.asarray(a.Theta), rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(np.asarray(b.P), np.asarray(a.P), rtol=1e-12, atol=1e-12)


def test_config_rejects_bad_options():
    with pytest.raises(ValueError, match="gain"):
        dmac_incr.Config(gain="none")
    with pytest.raises(ValueError, match="lam_c"):
        dmac_incr.Config(lam_c=1.5)


def test_presets_are_registered_and_dmac_is_untouched():
    assert control.PRESETS["dmac-incr"].kind == "dmac-incr"
    assert control.controller_of(control.PRESETS["dmac-incr-affine"]) is dmac_incr.CONTROLLER
    assert control.PRESETS["dmac"] == control.dmac.Config(
        sign_guard=True, centred_bounds=True, kq_init=-1.0, anti_windup=True)
    assert control.PRESETS["dmac-paper"] == control.dmac.Config(noise_variance=True, gain="sda")


def test_cli_runs_the_preset_and_refuses_an_unknown_one(env, tmp_path):
    from conftest import last_json, sfrj

    out = last_json(sfrj(env, "campaign", "run", "climb-23-36", "--controller",
                         "dmac-incr-affine", "--cases", "4", "--set", "steps=60",
                         "--histories", "none", "--out", str(tmp_path / "c"), "--json").stdout)
    assert out["cases"] == 4 and out["statuses"]["nonfinite"] == 0
    p = sfrj(env, "campaign", "run", "step", "--controller", "dmac-incrx", "--out",
             str(tmp_path / "d"), rc=2)
    assert "dmac-incr" in p.stderr
