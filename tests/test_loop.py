"""The closed loop (issue DMAC): vmap against a loop, the paper's step and double step.

Runs on the shipped table (the surrogate plant agrees with the Cantera plant to < 0.05 % thrust,
tests/test_surrogate.py), which is what makes 1000-step runs affordable here.
"""

import jax
import numpy as np
import pytest

from sfrj import commands, loop
from sfrj.control import dmac
from sfrj.physics import params as P


def _run(table, controller, command, n_steps, **kw):
    cfg = loop.LoopConfig(n_steps=n_steps).with_controller(controller)
    cases = loop.make_cases(command=command, **kw)
    hist, summ = loop.simulate(cases, cfg, table)
    return jax.tree_util.tree_map(np.asarray, hist), jax.tree_util.tree_map(np.asarray, summ)


@pytest.mark.parametrize("controller", ["dmac", "dmac-paper", "pi"])
def test_vmap_equals_loop(table, controller):
    """vmap over cases equals a Python loop of single-case runs to 1e-12 (the same arithmetic,
    batched: only reassociation inside XLA could differ, at round-off)."""
    n_steps = 40
    alpha = P.ALPHA_NOMINAL * np.array([0.9, 1.0, 1.12])
    eta_c = np.array([0.78, 0.70, 0.75])
    hist, _ = _run(table, controller, np.full(n_steps, 100.0), n_steps, alpha=alpha, eta_c=eta_c,
                   case_id=np.arange(3))
    # dmac-paper identifies near-marginal models (|DC gain| -> 0, ||X|| up to ~1e8, docs/controller.md
    # §5.3): the DARE's condition number amplifies XLA's batched-vs-single reassociation
    # round-off (1e-16) to ~1e-6 in K after ~30 steps. Bit-level agreement is asserted over the
    # steps before that; the whole run to 1e-5 (still 1000x below the 1 % band).
    exact = slice(None) if controller != "dmac-paper" else slice(0, 30)
    for i in range(3):
        h1, _ = _run(table, controller, np.full(n_steps, 100.0), n_steps, alpha=alpha[i],
                     eta_c=eta_c[i], case_id=[i])
        np.testing.assert_allclose(hist.thrust[i][exact], h1.thrust[0][exact], rtol=1e-12)
        np.testing.assert_allclose(hist.u[i][exact], h1.u[0][exact], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hist.K[i][exact], h1.K[0][exact], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hist.thrust[i], h1.thrust[0], rtol=1e-5)


def test_noise_depends_on_case_id_only(table):
    """The excitation stream derives from (seed, case id) alone: the same case in another batch
    position, or another batch, gives the same run; another seed a different one. (The shapes
    of test_vmap_equals_loop[dmac], 3 cases and 1 case x 40 steps: its programs, none of its
    own.)"""
    n = 40
    a, _ = _run(table, "dmac", np.full(n, 100.0), n, case_id=[5, 9, 2])
    b, _ = _run(table, "dmac", np.full(n, 100.0), n, case_id=[9, 2, 5])
    c, _ = _run(table, "dmac", np.full(n, 100.0), n, case_id=[5], seed=1)
    d, _ = _run(table, "dmac", np.full(n, 100.0), n, case_id=[5])
    np.testing.assert_array_equal(a.u[0], b.u[2])  # another position
    # another batch of another shape: a 1-case batch is compiled differently (round-off only,
    # tests/test_perf_equivalence.py), far below the excitation's own size (sigma_v 1e-3)
    np.testing.assert_allclose(a.u[0], d.u[0], rtol=1e-12, atol=1e-12)
    assert not np.allclose(a.u[0], c.u[0])


def _late_ok(thrust, target, window=50, tol=0.01):
    return np.all(np.abs(thrust[-window:] - target) <= tol * target)


@pytest.mark.parametrize("controller", ["dmac", "pi"])
def test_step_and_double_step(table, controller):
    """Paper Figs. 3-4: 100 N (step) and 100 -> 110 N at k = 200 (double step), 1000 steps:
    thrust within 1 % of the command over the last 50 steps."""
    step = np.full(1000, 100.0)
    double = commands.piecewise([100.0, 110.0], [200, 800])
    hist, _ = _run(table, controller, np.stack([step, double]), 1000, case_id=[0, 0])
    assert _late_ok(hist.thrust[0], 100.0)
    assert _late_ok(hist.thrust[1], 110.0)
    assert _late_ok(hist.thrust[1][:200], 100.0)  # the first segment too


def test_dmac_paper_pinned(table):
    """dmac-paper (exactly the paper: range bounds, K = 0 start, no guard) at the nominal point.

    Pinned behaviour: the nominal cowl gives 103.1 N > 100 N, so the normalized command and the
    equilibrium input have opposite signs and the bias-free model's secant DC gain has the right
    sign (docs/controller.md §10): the step converges. A case whose nominal thrust is below the command
    (alpha -10 %) has the secant gain's sign wrong and bursts away: it does not converge.
    """
    step = np.full(1000, 100.0)
    double = commands.piecewise([100.0, 110.0], [200, 800])
    hist, _ = _run(table, "dmac-paper", np.stack([step, double, step]), 1000,
                   alpha=P.ALPHA_NOMINAL * np.array([1.0, 1.0, 0.9]), case_id=[0, 0, 0])
    assert _late_ok(hist.thrust[0], 100.0)
    assert _late_ok(hist.thrust[1], 110.0)
    assert not _late_ok(hist.thrust[2], 100.0)


def test_burnout_masked(table):
    """A long run at 23 km burns out (86 s burn at the nominal cowl, docs/physics.md §4): the port
    stops at r_3,max and the thrust after burnout is NaN (masked)."""
    n = 2000  # 100 s > 86 s
    hist, summ = _run(table, "pi", np.full(n, 230.0), n, altitude=23e3)
    b = int(summ.burnout_step[0])
    assert 1500 < b < 1900
    assert np.all(np.isnan(hist.thrust[0, b:])) and np.all(np.isfinite(hist.thrust[0, :b]))
    assert hist.r_3[0, -1] == pytest.approx(P.R3_MAX)


def test_gain_none_runs_rls_but_never_a_gain(table):
    """``gain='none'`` (the benchmark's floor): the RLS still identifies (Theta moves), no gain
    is ever accepted and K stays at its initial value [0, 0, 0, K_q0]; an unknown gain is
    refused."""
    ccfg = loop.replace(loop.PRESETS["dmac"], gain="none")
    hist, _ = _run(table, ccfg, np.full(40, 100.0), 40, eta_c=[0.7, 0.75, 0.8, 0.85])
    assert not hist.gain_accepted.any()
    np.testing.assert_array_equal(hist.K, np.broadcast_to([0.0, 0.0, 0.0, -1.0], hist.K.shape))
    assert np.abs(hist.Theta[:, -1]).max() > 0.0  # identified
    assert np.all(np.isfinite(hist.thrust))
    with pytest.raises(ValueError, match="gain must be"):
        dmac.Config(gain="bogus")
