"""The lagged-regressor option of the incremental DMAC (``input_lags`` / ``output_lags`` of
sfrj/control/dmac_incr.py, docs/controller.md §13.4) against its slow twins.

1. The lagged RLS against the batch weighted least-squares minimizer on the same regressors
   rebuilt from the loop's histories (zero before the start, as the loop's state), for
   (n_y, n_u) = (1, 3) and (2, 2, affine), at steps 20 and 79: observed <= 1.5e-13 relative in
   Theta, information matrices of condition number <= 2.7e3; tolerance 1e-10 (rounding grows
   with that condition number and the 80 recursions; as tests/test_dmac_incr.py).
2. The batched loop against :func:`sfrj.reference.simulate_reference` extended to lags (the
   regressor histories, the realization and its DC gain in NumPy, SciPy DARE gains with an
   eigenvalue test), 4 cases x 80 steps with a command step: same accept/reject decisions;
   thrust 1e-10 relative, u and K 1e-9 relative + 1e-11 absolute (the two loops differ by the
   gain solvers' rounding only, ~1e-12 per step; observed thrust <= 2.4e-15 relative, u <=
   5e-14 and K <= 5.2e-13 absolute: about three decades left for other CPUs and XLA versions).
3. The realization: lqi.lagged_realization equals the reference's NumPy one exactly (the same
   entries copied), and the entry lists of the Hewer kernels stack to the same augmented
   system (exact); the DC gain from the summed model C (I - sum A_i)^-1 sum B_j (Cramer) equals
   lqi.dc_gain of the realization (bordered LU determinants) to 1e-10 relative (two roundings
   of a ratio of determinants of moderate condition); the Hewer gain of a lagged model
   equals lqi.dmac_gain (SDA-30) on its realization to 1e-9 relative (both converge to the
   same DARE solution, each to ~1e-12).
4. Options: validation and the spec's ``[controller_options]`` (bad values exit 2 with the field).
"""

import functools

import jax
import numpy as np
import pytest

from sfrj import control, loop
from sfrj.control import _hewer, dmac_incr, lqi
from sfrj.control.base import N_XI
from sfrj.reference import realize_lagged, simulate_reference

STEPS = 80


CONFIGS = {
    "n_y=1, n_u=3": dmac_incr.Config(error_weight=30.0, input_lags=3),
    "n_y=2, n_u=2, affine": dmac_incr.Config(error_weight=30.0, affine=True, output_lags=2,
                                              input_lags=2),
}


@pytest.fixture(scope="module")
def runs(table, cases):
    out = {}
    for name, ccfg in CONFIGS.items():
        out[name] = loop.simulate(cases, loop.LoopConfig(n_steps=STEPS, controller=ccfg), table)
    return out


@pytest.mark.parametrize("name", list(CONFIGS))
def test_lagged_rls_equals_batch_least_squares(cases, runs, name):
    ccfg = CONFIGS[name]
    n_y, n_u = ccfg.output_lags, ccfg.input_lags
    hist, summ = runs[name]
    s, lam, R_theta = ccfg.increment_scale, 0.999, 1e2
    for i in range(cases.command.shape[0]):
        lo, hi = np.asarray(summ.bounds_lo[i]), np.asarray(summ.bounds_hi[i])
        y = np.stack([np.asarray(hist.p_t4[i]), np.asarray(hist.X_CO[i]),
                      np.asarray(hist.thrust[i])], axis=1)
        xi = 2.0 * (y - lo) / (hi - lo) - 1.0
        dxi = np.vstack([np.zeros((1, N_XI)), np.diff(xi, axis=0)])  # dxi_0 = 0
        du = np.diff(np.concatenate([[0.0], np.asarray(hist.u[i])]))  # u_{-1} = 0

        def lagged(x, j):  # x_{k-j} for k = 0.., zero before the start
            return np.concatenate([np.zeros((j,) + x.shape[1:]), x[:len(x) - j]])

        # update at step k >= 2: regressor s [dxi_{k-1} .. dxi_{k-n_y}; du_{k-1} .. du_{k-n_u}
        # (; 1)], target s dxi_k
        ks = np.arange(2, STEPS)
        cols = ([s * lagged(dxi, 1 + j)[ks] for j in range(n_y)]
                + [s * lagged(du, 1 + j)[ks, None] for j in range(n_u)]
                + ([np.ones((len(ks), 1))] if ccfg.affine else []))
        phi = np.concatenate(cols, axis=1)
        assert phi.shape[1] == N_XI * n_y + n_u + int(ccfg.affine)
        tgt = s * dxi[ks]
        for last in (20, STEPS - 1):
            m = ks <= last
            w = lam ** (last - ks[m])
            info = lam ** m.sum() * R_theta * np.eye(phi.shape[1]) + (phi[m].T * w) @ phi[m]
            theta = np.linalg.solve(info, (phi[m].T * w) @ tgt[m]).T
            got = np.asarray(hist.Theta[i, last])
            assert np.linalg.norm(got - theta) <= 1e-10 * np.linalg.norm(theta), (i, last)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_batched_lagged_loop_equals_the_reference_loop(table, cases, runs, name):
    cfg = loop.LoopConfig(n_steps=STEPS, controller=CONFIGS[name])
    fast, _ = runs[name]
    ref = simulate_reference(cases, cfg, table)
    assert ref.K.shape[-1] == CONFIGS[name].n_z + 1 == np.asarray(fast.K).shape[-1]
    np.testing.assert_array_equal(np.asarray(fast.gain_accepted), ref.gain_accepted)
    np.testing.assert_allclose(np.asarray(fast.thrust), ref.thrust, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(fast.u), ref.u, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(fast.K), ref.K, rtol=1e-9, atol=1e-11)
    assert ref.gain_accepted[:, 10:].mean() > 0.9
    assert np.all(np.abs(ref.thrust[1:3, -5:] - 105.0) < 1.05)


LAGS = [(1, 2), (1, 3), (1, 4), (2, 1), (2, 2), (3, 1), (4, 4)]


def _random_theta(rng, n_y, n_u, affine=False):
    """A stable, controllable-looking lagged model: small A_i, B_j of the plant's sign."""
    A = [0.3 * rng.normal(size=(N_XI, N_XI)) / n_y for _ in range(n_y)]
    B = [np.array([0.1, 0.2, -0.5]) + 0.1 * rng.normal(size=N_XI) for _ in range(n_u)]
    return np.column_stack([*A, *B] + ([rng.normal(size=N_XI)] if affine else []))


@pytest.mark.parametrize("lags", LAGS)
def test_realization_and_its_dc_gain(lags):
    n_y, n_u = lags
    rng = np.random.default_rng(7)
    C = np.array([[0.0, 0.0, 1.0]])
    for _ in range(5):
        Theta = _random_theta(rng, n_y, n_u, affine=True)
        A, B = lqi.lagged_realization(Theta, n_y, n_u)
        A_np, B_np, C_np = realize_lagged(Theta, n_y, n_u)
        np.testing.assert_array_equal(np.asarray(A), A_np)  # exact: the same entries copied
        np.testing.assert_array_equal(np.asarray(B), B_np)
        np.testing.assert_array_equal(np.asarray(lqi.lagged_output_map(C, n_y, n_u)), C_np)
        g_ss = float(lqi.dc_gain(A, B, C_np))
        A_sum = sum(Theta[:, N_XI * i:N_XI * (i + 1)] for i in range(n_y))
        B_sum = sum(Theta[:, N_XI * n_y + j] for j in range(n_u))
        g_sum = float((C @ np.linalg.solve(np.eye(N_XI) - A_sum, B_sum))[0])
        assert abs(g_ss - g_sum) <= 1e-10 * abs(g_sum)
        # the batched Cramer rule of the Hewer path on the summed model
        g_bl = float(_hewer._bl_dc_gain(A_sum[:, :, None], B_sum[:, None], C)[0])
        assert abs(g_bl - g_sum) <= 1e-10 * abs(g_sum)
        if N_XI * n_y + n_u - 1 <= _hewer.HEWER_MAX_NZ:  # the entry lists: the same system
            Aa, b = _hewer._lagged_lists(np.asarray(Theta)[:, :, None], C, n_y, n_u)
            Aa_ref, Ba_ref = lqi.lqi_augment(A_np, B_np, C_np)
            np.testing.assert_array_equal(np.asarray(_hewer._el_stack(Aa, 1))[:, :, 0], Aa_ref)
            np.testing.assert_array_equal(np.asarray(_hewer._el_stack(b, 1))[:, 0],
                                          np.asarray(Ba_ref)[:, 0])


@pytest.mark.parametrize("lags", [(1, 2), (1, 4), (2, 1), (2, 2)])
def test_hewer_gain_of_a_lagged_model_equals_sda(lags):
    n_y, n_u = lags
    n_z = N_XI * n_y + n_u - 1
    rng = np.random.default_rng(11)
    N = 6
    Theta = np.stack([_random_theta(rng, n_y, n_u) for _ in range(N)])
    C = np.array([[0.0, 0.0, 1.0]])
    C_ss = np.asarray(lqi.lagged_output_map(C, n_y, n_u))
    Q = np.diag([1.0] * n_z + [30.0])
    R = np.array([[1.0]])
    # both solvers jitted as the loop runs them (inside its compiled step): one program each per
    # lag pair, not one per eager op and while loop (the test took ~4x as long eagerly; same K
    # to every printed digit). hewer_gain builds C, Q and R into its kernels: closed over.
    sda_gain = jax.jit(functools.partial(lqi.dmac_gain, n_xi=n_z, sign_guard=True))
    hewer = jax.jit(lambda Theta, K_prev, g_prev: control.hewer_gain(
        Theta, C, Q, R, K_prev, g_prev, sign_guard=True, output_lags=n_y, input_lags=n_u))
    sda = [sda_gain(np.column_stack(realize_lagged(t, n_y, n_u)[:2]), C_ss, Q, R,
                    np.zeros((1, n_z + 1))) for t in Theta]
    assert all(bool(g.accepted) for g in sda)
    K_sda = np.stack([np.asarray(g.K) for g in sda])
    # warm start near the answer (as in the loop: the last accepted gain), so the Hewer steps
    # and their certificate decide, not the SDA fallback
    K_prev = K_sda * (1.0 + 1e-3 * rng.normal(size=K_sda.shape))
    res, g_ref = hewer(Theta, K_prev, np.full(N, -1.0))
    assert np.all(np.asarray(res.accepted))
    assert np.all(np.asarray(res.certificate) == 0.0)  # Lyapunov-certified, not the fallback
    np.testing.assert_allclose(np.asarray(res.K), K_sda, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(res.dc_gain), [float(g.dc_gain) for g in sda],
                               rtol=1e-10)
    # from a zero start (not stabilizing): SDA fallback or certified steps, the same gain
    res0, _ = hewer(Theta, np.zeros_like(K_sda), np.full(N, np.nan))
    np.testing.assert_allclose(np.asarray(res0.K), K_sda, rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- options


def test_defaults_are_the_unlagged_model_and_the_preset():
    c = dmac_incr.Config()
    assert (c.input_lags, c.output_lags, c.n_z, c.lagged) == (1, 1, 3, False)
    lag = control.PRESETS["dmac-incr-lag"]
    assert lag == dmac_incr.Config(error_weight=30.0, affine=True, input_lags=4)
    assert lag.n_z == 6 and control.controller_of(lag) is dmac_incr.CONTROLLER


@pytest.mark.parametrize("kw", [{"input_lags": 0}, {"output_lags": 5}, {"input_lags": 2.0},
                                {"output_lags": True}, {"output_lags": 3}])
def test_config_rejects_bad_lags(kw):
    with pytest.raises(ValueError, match="lags"):
        dmac_incr.Config(**kw)


def test_sda_takes_any_lags():
    assert dmac_incr.Config(output_lags=4, input_lags=4, gain="sda").n_z == 15


def test_spec_accepts_lags_and_changes_nothing_without_them():
    from campaigns import specs as specmod
    from campaigns.execution import engine

    base = {"name": "lag-test", "cases": 4, "steps": 80, "histories": "none",
            "controller": "dmac-incr-affine"}
    spec = specmod.resolve({**base, "controller_options": {"input_lags": 2, "output_lags": 2}})
    c = engine.loop_config(spec, "dmac-incr-affine").controller
    assert (c.input_lags, c.output_lags, c.affine) == (2, 2, True)
    assert engine.loop_config(spec, "pi").controller == control.PRESETS["pi"]  # ignored there
    bare = specmod.resolve(base)
    assert "controller_options" not in bare
    assert engine.loop_config(bare, "dmac-incr-lag").controller == control.PRESETS["dmac-incr-lag"]


@pytest.mark.parametrize("options,field", [({"input_lags": 0}, "input_lags"),
                                           ({"input_lags": 5}, "input_lags"),
                                           ({"output_lags": "2"}, "output_lags"),
                                           ({"output_lags": 1.5}, "output_lags"),
                                           ({"output_lags": 3, "input_lags": 2}, "input_lags")])
def test_spec_refuses_bad_lags(options, field):
    from campaigns import specs as specmod
    from campaigns.core.errors import BadInput

    with pytest.raises(BadInput) as exc:
        specmod.resolve({"name": "x", "controller": "dmac-incr", "controller_options": options})
    assert exc.value.field == f"controller_options.{field}"
    # with the SDA gain a large realization is allowed
    if options == {"output_lags": 3, "input_lags": 2}:
        specmod.resolve({"name": "x", "controller": "dmac-incr",
                         "controller_options": {**options, "gain": "sda"}})


def test_a_bad_lag_exits_2_with_one_line(tmp_path, capsys):
    from conftest import main_rc

    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\ncases = 4\nsteps = 80\ncontroller = "dmac-incr"\n'
                 "[controller_options]\ninput_lags = 9\n")
    rc = main_rc(["campaign", "run", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "controller_options.input_lags" in err and "[1, 4]" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_options_the_preset_cannot_take_exit_2(tmp_path, capsys):
    """output_lags = 2 passes the options' own check (3 * 2 + 1 - 1 <= 8) but with the
    dmac-incr-lag preset's input_lags = 4 the realization has 9 states: refused when the spec
    is resolved, with the field (before, only when the engine built the loop, after the run's
    plan line), and by the engine too; fine for the other incremental presets."""
    from conftest import main_rc

    from campaigns import specs as specmod
    from campaigns.core.errors import BadInput
    from campaigns.execution import engine

    raw = {"name": "x", "controller": "dmac-incr-lag", "controller_options": {"output_lags": 2}}
    with pytest.raises(BadInput) as exc:
        specmod.resolve(dict(raw))
    assert exc.value.field == "controller_options.output_lags"
    spec = specmod.resolve(dict(raw, controller="dmac-incr"))
    assert engine.loop_config(spec, "dmac-incr").controller.n_z == 6  # fine for the others
    with pytest.raises(BadInput) as exc:
        engine.loop_config(spec, "dmac-incr-lag")
    assert exc.value.field == "controller_options.output_lags"
    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\ncases = 4\nsteps = 80\ncontroller = "dmac-incr-lag"\n'
                 "[controller_options]\noutput_lags = 2\n")
    rc = main_rc(["campaign", "run", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "controller_options.output_lags" in err and not (tmp_path / "o").exists()
