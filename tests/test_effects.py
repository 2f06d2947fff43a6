"""The plant effects (issue 14, sfrj/physics/effects.py): actuator, fuel thermal lag, sensors,
trajectory, unstart, faults, the identity magnitudes and bad configurations.

Every effect is checked against an independent computation (a closed form, SciPy, or a NumPy
recursion on the run's own histories, or a direct ``plant.solve``); each tolerance carries its
reason. The closed-loop runs are few and shared (module-scoped fixtures, 4 cases each, 200
steps): each compiled run costs ~10-15 s of CPU (compilation), so the effects whose checks do not
interfere share a run (three runs in all).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import lfilter

from sfrj import loop
from sfrj.physics import effects as fx
from sfrj.physics import plant
from sfrj.physics.effects import EffectParams, EffectsConfig, make_effect_params
from sfrj.physics.params import (
    ALPHA_NOMINAL,
    ETA_C_NOMINAL,
    R0_NOMINAL,
    R3_INITIAL,
    U_SCALE,
    make_params,
)

N = 200  # closed-loop steps
DT = 0.05
FAULT_STEP = 100
# a feasible thrust command with two steps (the cowl moves, the actuator hits its rate limit)
COMMAND = np.where(np.arange(N) < 20, 103.0, np.where(np.arange(N) < 120, 115.0, 95.0))


def _np(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def _run(table, fx_cfg: EffectsConfig | None, **case_kw):
    cfg = loop.LoopConfig(n_steps=N)
    if fx_cfg is not None:
        cfg = loop.replace(cfg, effects=fx_cfg)
    cases = loop.make_cases(command=COMMAND, case_id=np.arange(4), **case_kw)
    hist, summ = loop.simulate(cases, cfg, table)
    return _np(hist), _np(summ)


@jax.jit
def _solve(altitude, mach, r_0, r_3, eq, mods=None):
    """The plant solved cold (PlantConfig's 12 passes: 1e-9 relative everywhere), nominal alpha
    and eta_c (the cases below use them)."""
    pr = make_params(altitude, mach, ALPHA_NOMINAL, ETA_C_NOMINAL)
    return plant.solve(pr, r_0, r_3, eq, mods=mods)


def _direct(h, i, eq, mods=None):
    """The cold plant at every step of case ``i`` of the history ``h``: its (altitude, Mach)
    where the run has a trajectory (else 30 km, M 3.25), its applied r_0 and its r_3. Always
    [N]-shaped, so that ``_solve`` compiles once per kind of ``mods``."""
    alt = h.altitude[i] if h.altitude is not None else np.full(N, 30e3)
    mach = h.mach[i] if h.mach is not None else np.full(N, 3.25)
    return _np(_solve(alt, mach, h.r_0[i], h.r_3[i], eq, mods))


def _rtol(h, i):
    """Per step: 1e-6 relative (the loop's warm 5-pass fixed point converges to ~1e-8 where the
    cowl moves smoothly), or 10x the fixed-point residual the history reports where a jump (a
    fault step, a command step at the rate limit) left it larger (contraction ~0.1: the error
    of the last pass is below its residual)."""
    return np.maximum(1e-6, 10 * h.residual[i])


def _close(got, want, rtol):
    bad = np.abs(got / want - 1) >= rtol
    assert not bad.any(), (np.flatnonzero(bad), got[bad], want[bad])


# --- shared closed-loop runs -------------------------------------------------------------------
@pytest.fixture(scope="module")
def base(table):
    """No effect at all (the quasi-static loop)."""
    return _run(table, None)


# the actuator of 1b: tau_a 0.1 s, 10 mm/s, delay 1, k_e 0.8
ACT = dict(tau_a=0.1, rate=10.0, k_e=0.8)
SENSOR_DELAY = (0, 1, 2)
TAU_S = (0.1, 0.0, 0.2)
NOISE = (0.01, 0.02, 0.005)
ALT_RAMP = np.linspace(23e3, 36e3, N)
MACH_RAMP = np.linspace(3.25, 2.6, N)
MACH_UNSTART = np.linspace(3.25, 2.5, N)


@pytest.fixture(scope="module")
def combo(table):
    """One run, 4 cases, of the trajectory + actuator (delay 1) + sensors + effectiveness and
    throat faults (each check below reads only what its effect sets, so they share the run):
    0: climb 23 -> 36 km slowing 3.25 -> 2.6, no fault, no noise;
    1: 30 km slowing 3.25 -> 2.5 (the inlet margin goes negative: unstart), effectiveness
       fault (0.5);
    2: 30 km, M 3.25 throughout, throat fault (+5 %);
    3: 30 km, M 3.25 throughout, sensor noise.
    The fault magnitudes of the other cases are the identity (fault_ke 1, fault_throat 0)."""
    inf = np.inf
    effects = dict(
        **ACT, tau_s=TAU_S,
        noise=np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], NOISE], float),
        fault_step=np.array([inf, FAULT_STEP, FAULT_STEP, inf]),
        fault_ke=np.array([1.0, 0.5, 1.0, 1.0]),
        fault_throat=np.array([0.0, 0.0, 0.05, 0.0]))
    alt = np.stack([ALT_RAMP, np.full(N, 30e3), np.full(N, 30e3), np.full(N, 30e3)])
    mach = np.stack([MACH_RAMP, MACH_UNSTART, np.full(N, 3.25), np.full(N, 3.25)])
    cfg = EffectsConfig(trajectory=True, actuator=True, actuator_delay=1, sensors=True,
                        sensor_delay=SENSOR_DELAY, faults=("effectiveness", "throat"))
    return _run(table, cfg, effects=effects, altitude=alt[:, 0], mach=mach[:, 0],
                altitude_profile=alt, mach_profile=mach)


BETA = np.array([1.0, 0.5, 0.2, 0.8])
KAPPA = 1e-7


@pytest.fixture(scope="module")
def lagged(table):
    """The fuel thermal lag (kappa 1e-7 m^2/s, beta per case) with the actuator at delay 0 and
    the stuck fault, one run: case 0 has every identity magnitude (beta 1, tau_a 0, rate inf,
    k_e 1, no fault: items 2 and 7), case 1 the actuator of 1b stuck from step 100, cases 2, 3
    the identity actuator."""
    inf = np.inf
    effects = dict(beta=BETA, kappa=KAPPA, tau_a=np.array([0.0, 0.1, 0.0, 0.0]),
                   rate=np.array([inf, 10.0, inf, inf]), k_e=np.array([1.0, 0.8, 1.0, 1.0]),
                   fault_step=np.array([inf, FAULT_STEP, inf, inf]))
    cfg = EffectsConfig(fuel_lag=True, actuator=True, faults=("stuck",))
    return _run(table, cfg, effects=effects)


# --- the NumPy actuator recursion (items 1b, 6) ------------------------------------------------
def _actuator_np(u, tau, rho, d, k_e, fault_step=np.inf, fault_ke=1.0, stuck=False):
    """``(r_0, rate_limited)`` of the docs' recursion on the history's commands ``u``:
    a_{k+1} = a_k + clip((1 - exp(-dt/tau)) (u_{k-d} - a_k), +-rho dt) (a frozen from the fault
    on if ``stuck``), r_0[k] = r̄_0 - 1e-3 k_e(k) a_k with k_e(k) = k_e fault_ke after the
    fault."""
    blend = 1.0 - np.exp(-DT / tau) if tau > 0 else 1.0
    a, r_0, lim = 0.0, [], []
    for k in range(len(u)):
        ke = k_e * fault_ke if k >= fault_step else k_e
        r_0.append(R0_NOMINAL - 1e-3 * ke * a)
        u_d = u[k - d] if k >= d else 0.0
        move = blend * (u_d - a)
        lim.append(abs(move) > rho * DT)
        if not (stuck and k >= fault_step):
            a = a + np.clip(move, -rho * DT, rho * DT)
    return np.array(r_0), np.array(lim)


# --- 1. actuator -------------------------------------------------------------------------------
def _actuate_step_response(cfg, p, n=300):
    """``a_k`` for k = 1..n after a unit step command from k = 0 (``effects.actuate`` alone)."""
    st = fx.init_state(cfg, p, jnp.zeros(3), 0.0)

    def step(st, k):
        st, _ = fx.actuate(cfg, p, st, jnp.asarray(1.0), k, DT)
        return st, st.a

    return np.asarray(jax.lax.scan(step, st, jnp.arange(n))[1])


@pytest.mark.parametrize("delay", [0, 3])
def test_actuator_alone_closed_forms(delay):
    """A unit step command through ``actuate``: lag only gives a_k = 1 - exp(-k dt/tau) exactly
    (the discrete recursion 1 - a_{k+1} = exp(-dt/tau) (1 - a_k) is that closed form); rate
    only gives the ramp min(k rho dt, 1); a delay d shifts both by d steps (a_k = 0 for k <= d).
    Tolerance 1e-13: round-off accumulated over 300 steps of one add each (a <= 1)."""
    k = np.arange(1, 301) - delay  # a_k (after k commands) sees k - d of them
    cfg = EffectsConfig(actuator=True, actuator_delay=delay)
    lag = _actuate_step_response(cfg, EffectParams(tau_a=0.2))
    np.testing.assert_allclose(lag, np.where(k > 0, -np.expm1(-np.maximum(k, 0) * DT / 0.2), 0.0),
                               rtol=0, atol=1e-13)
    ramp = _actuate_step_response(cfg, EffectParams(tau_a=0.0, rate=3.0))
    np.testing.assert_allclose(ramp, np.clip(k * 3.0 * DT, 0.0, 1.0), rtol=0, atol=1e-13)
    assert ramp[-1] == 1.0  # settles exactly on the command


def test_actuator_closed_loop_recursion(combo):
    """The history's applied r_0 (and rate-limit flags) equal the NumPy actuator recursion on
    the history's commands u, and r_0_cmd is r̄_0 - 1e-3 u. Tolerance 1e-15 m on r_0 (~2e-14
    relative): the same recursion in another order of operations, a few ulps of a <= 5.7 mm."""
    h, _ = combo
    i = 0  # no fault
    np.testing.assert_allclose(h.r_0_cmd[i], R0_NOMINAL - U_SCALE * h.u[i], rtol=0, atol=1e-17)
    r_0, lim = _actuator_np(h.u[i], ACT["tau_a"], ACT["rate"], 1, ACT["k_e"])
    np.testing.assert_allclose(h.r_0[i], r_0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(h.rate_limited[i], lim)
    assert 3 <= lim.sum() < N - 3  # both regimes are exercised
    # the cowl does lag the command: the applied r_0 differs from the commanded one
    assert np.max(np.abs(h.r_0[i][1:] - h.r_0_cmd[i][:-1])) > 1e-4


# --- 2. fuel lag -------------------------------------------------------------------------------
def test_fuel_lag_alone_vs_ode():
    """``fuel_lag`` stepped with rdot_qs stepping 1e-4 -> 1.3e-4 m/s against solve_ivp of
    d rdot_e/dt = (rdot_qs - rdot_e) rdot_e^2 / kappa (kappa 1e-7: tau = 10 s at 1e-4). The
    step is an exponential Euler with tau frozen over the step: first order, local error
    dt^2/2 d(1/tau)/dt (rdot_qs - rdot_e) = dt^2 rdot_e rdot_e' (rdot_qs - rdot_e) / kappa
    (2.2e-10 m/s at the first step). The global error is bounded by the sum of the local ones
    along the reference (the step contracts errors), ~3e-8 m/s here; observed 1.4e-8 (1e-4
    relative). Halving dt halves the error (first order)."""
    p = EffectParams(kappa=KAPPA)
    cfg = EffectsConfig(fuel_lag=True)

    def run(dt, n):
        st = fx.init_state(cfg, p, jnp.zeros(3), 1e-4)

        def step(st, _):
            st = fx.fuel_lag(p, st, 1.3e-4, dt)
            return st, st.rdot_e

        return np.asarray(jax.lax.scan(step, st, None, length=n)[1])

    t = DT * np.arange(1, 301)
    sol = solve_ivp(lambda _, r: (1.3e-4 - r) * r**2 / KAPPA, (0, t[-1]), [1e-4], t_eval=t,
                    rtol=1e-12, atol=1e-18, method="DOP853")
    ref = sol.y[0]
    rdot_dot = (1.3e-4 - ref) * ref**2 / KAPPA
    bound = np.sum(DT**2 * ref * rdot_dot * (1.3e-4 - ref) / KAPPA)
    err = np.abs(run(DT, 300) - ref)
    assert err.max() < bound, (err.max(), bound)
    assert err.max() < 2e-4 * 1.3e-4
    err2 = np.abs(run(DT / 2, 600)[1::2] - ref)
    assert 0.4 < err2.max() / err.max() < 0.6  # first order in dt
    assert ref[-1] > 1.15e-4  # 15 s = 1.5 tau: the lag did move


def test_fuel_lag_closed_loop_recursion(lagged, table):
    """The histories do not carry rdot_qs; it is recovered from the port growth
    r_3[k+1] - r_3[k] = (beta rdot_qs + (1 - beta) rdot_e) dt, checked against a direct cold
    solve with PlantMods(rdot_e, beta) at every step (_rtol: the warm fixed point's error, which
    rdot ~ p_4^n only shrinks; the differenced r_3 adds ~1e-12/beta; observed <= 1.3e-7). Then
    rdot_e[k+1] = rdot_e[k] + (1 - exp(-dt kappa^-1 rdot_e^2)) (rdot_qs - rdot_e) is reproduced
    to 1e-13 relative (rdot_qs's ~1e-11 error enters times the blend ~2e-3)."""
    h, _ = lagged
    np.testing.assert_array_equal(h.r_0[0][0], R0_NOMINAL)
    np.testing.assert_array_equal(h.r_3[:, 0], R3_INITIAL)
    for i in range(1, 4):
        b, re = BETA[i], h.rdot_e[i]
        rdot_fuel = np.diff(h.r_3[i]) / DT
        rdot_qs = (rdot_fuel - (1 - b) * re[:-1]) / b
        o = _direct(h, i, table, plant.PlantMods(rdot_e=jnp.asarray(re), beta=jnp.asarray(b)))
        tol = _rtol(h, i)[:-1]
        _close(rdot_qs, o.rdot[:-1], tol)
        _close(rdot_fuel, o.rdot_fuel[:-1], tol)
        # rdot_e starts at the quasi-static rate (of the cold start at r̄_0, r_3 initial)
        _close(re[:1], o.rdot[:1], 1e-7)
        tau = KAPPA / re[:-1] ** 2
        pred = re[:-1] + -np.expm1(-DT / tau) * (rdot_qs - re[:-1])
        np.testing.assert_allclose(re[1:], pred, rtol=1e-13, atol=0)
        assert np.ptp(re) > 1e-3 * re[0]  # rdot_e did move


# --- 3. sensors --------------------------------------------------------------------------------
def _lag_delay_np(y, tau_s, delays):
    """NumPy/SciPy sensors: per channel a first-order lag (lfilter, initial state the first
    value) then an integer delay (the first value held before)."""
    out = np.empty_like(y)
    for i, (tau, d) in enumerate(zip(tau_s, delays, strict=True)):
        x = y[:, i]
        if tau > 0:
            c = 1.0 - np.exp(-DT / tau)
            lagged = lfilter([c], [1.0, -(1.0 - c)], x, zi=[(1.0 - c) * x[0]])[0]
        else:
            lagged = x
        out[:, i] = np.concatenate([np.full(d, x[0]), lagged[:len(x) - d]])
    return out


def test_sense_alone_vs_lfilter():
    """``sense`` on a known sequence equals lfilter plus an integer shift per channel (1e-12
    relative: the same recursion, reassociated), and the noise is y_lag[k - d] (1 + sigma eps)
    exactly."""
    rng = np.random.default_rng(0)
    n = 120
    y = np.column_stack([2e4 + 3e3 * np.sin(np.arange(n) / 7.0), 1e-2 + rng.random(n) * 1e-2,
                         100 + 10 * (np.arange(n) >= 30)])
    eps = rng.standard_normal((n, 3))
    delays, tau_s, noise = (2, 0, 5), (0.1, 0.0, 0.3), (0.01, 0.02, 0.0)
    cfg = EffectsConfig(sensors=True, sensor_delay=delays)

    def run(noise):
        p = EffectParams(tau_s=jnp.asarray(tau_s), noise=jnp.asarray(noise))
        st = fx.init_state(cfg, p, jnp.asarray(y[0]), None)

        def step(st, inp):
            ym, st = fx.sense(cfg, p, st, *inp, DT)
            return st, ym

        return np.asarray(jax.lax.scan(step, st, (jnp.asarray(y), jnp.asarray(eps)))[1])

    ref = _lag_delay_np(y, tau_s, delays)
    np.testing.assert_allclose(run((0.0, 0.0, 0.0)), ref, rtol=1e-12)
    np.testing.assert_array_equal(run((0.0, 0.0, 0.0))[:, 1], y[:, 1])  # no lag, no delay
    np.testing.assert_allclose(run(noise), ref * (1 + np.asarray(noise) * eps), rtol=1e-12)


def _true_y(h, i):
    return np.column_stack([h.p_t4[i], h.X_CO[i], h.thrust[i]])


def test_sensors_closed_loop_noise_free(combo):
    """Noise 0: the history's y_meas is the lag + delay of the history's true p_t4, X_CO and
    thrust (no burnout in 200 steps). Tolerance 1e-7 relative: the sensors start on the cold
    solve of k = 0, the NumPy filter on the history's (warm-started) k = 0 point, equal to the
    fixed point's convergence (~1e-8); the filter itself adds only round-off."""
    h, _ = combo
    assert not h.burnt.any()
    for i in range(3):
        np.testing.assert_allclose(h.y_meas[i], _lag_delay_np(_true_y(h, i), TAU_S, SENSOR_DELAY),
                                   rtol=1e-7)


def test_sensors_closed_loop_noise(combo):
    """Noise > 0: y_meas / (lag + delay of the truth) - 1 has the requested std per channel
    (200 samples: the std's standard error is ~5 %, bound 25 %; the mean within 5 standard
    errors), and DMAC's z is computed from the MEASURED thrust on the run's bounds, not from
    the true one. The bounds are RunSummary.bounds_lo/hi (those of step 0): this case flies a
    constant condition, so the followed envelope is the same at every knot and the bounds move
    by round-off only (1e-12 on z, which is O(1))."""
    h, s = combo
    i = 3
    dev = h.y_meas[i] / _lag_delay_np(_true_y(h, i), TAU_S, SENSOR_DELAY) - 1
    for c in range(3):
        assert abs(dev[:, c].std() / NOISE[c] - 1) < 0.25, (c, dev[:, c].std())
        assert abs(dev[:, c].mean()) < 5 * NOISE[c] / np.sqrt(N)
    lo, hi = s.bounds_lo[i, 2], s.bounds_hi[i, 2]

    def z_of(y):
        return 2 * (h.command[i] - lo) / (hi - lo) - 2 * (y - lo) / (hi - lo)

    np.testing.assert_allclose(h.z[i], z_of(h.y_meas[i][:, 2]), rtol=0, atol=1e-12)
    assert np.max(np.abs(h.z[i] - z_of(h.thrust[i]))) > 1e-3


# --- 4. trajectory -----------------------------------------------------------------------------
def test_trajectory_plant_follows_profiles(combo, table):
    """The history's altitude and Mach are the profiles (exactly); at every step a cold solve at
    (altitude_k, mach_k, r_0_k, r_3_k) gives the history's thrust and p_t4 within 1e-6
    relative (_rtol: along this fast ramp, 1.3 km and 0.065 Mach per second with the cowl at
    its rate limit, the warm 5-pass point lags the cold one by up to ~9e-7 in thrust, residuals
    up to ~2e-6 at the jumps; far from the ~1e-8 of a slow run)."""
    h, _ = combo
    np.testing.assert_array_equal(h.altitude[0], ALT_RAMP)
    np.testing.assert_array_equal(h.mach[0], MACH_RAMP)
    np.testing.assert_array_equal(h.altitude[1], np.full(N, 30e3))
    np.testing.assert_array_equal(h.mach[1], MACH_UNSTART)
    for i in (0, 1):
        o = _direct(h, i, table)
        _close(h.thrust[i], o.thrust, _rtol(h, i))
        _close(h.p_t4[i], o.p_t4, _rtol(h, i))
        assert _rtol(h, i).max() < 1e-4
    # the flight condition is felt: p_t4 falls by far more than the cowl could explain
    assert h.p_t4[0][-1] < 0.5 * h.p_t4[0][0]


def test_trajectory_knots_and_interp():
    """knot_steps spans the run (first and last included, increasing); _interp_bounds is linear
    between the knots (np.interp, exact at the knots)."""
    ks = loop.knot_steps(N, 17)
    assert ks[0] == 0 and ks[-1] == N - 1 and np.all(np.diff(ks) > 0) and len(ks) == 17
    lo = np.column_stack([ks * 1.0, ks**2 * 1.0, -ks * 2.0])
    hi = lo + 1.0
    for k in (0, 13, 50, ks[5], N - 1):
        b = loop._interp_bounds(k, jnp.asarray(ks, float), jnp.asarray(lo), jnp.asarray(hi))
        ref = np.array([np.interp(k, ks, lo[:, c]) for c in range(3)])
        np.testing.assert_allclose(np.asarray(b.lo), ref, rtol=1e-15)
        np.testing.assert_allclose(np.asarray(b.hi), ref + 1.0, rtol=1e-15)


# --- 5. unstart --------------------------------------------------------------------------------
def test_unstart_margin_and_count(combo, table):
    """Slowing to M 2.5 drives the inlet margin negative: the history's margin equals a direct
    cold solve's at every step (_rtol, absolute: the margin is 1 - p_t2/(pi_crit p_t0) with
    p_t2/(pi_crit p_t0) ~ 0.5-1, so its error is at most p_t2's relative one), and
    RunSummary.unstart_steps counts the steps with a negative
    direct margin (no burnout). Cases 0, 1 and 3 (case 2's throat fault changes the plant; its
    count is checked on its own history)."""
    h, s = combo
    assert s.unstart_steps[2] == np.sum((h.inlet_margin[2] < 0) & ~h.burnt[2])
    for i in (0, 1, 3):
        margin = _direct(h, i, table).inlet_margin
        tol = _rtol(h, i)
        assert np.all(np.abs(h.inlet_margin[i] - margin) < tol)
        assert np.all(np.abs(margin) > tol)  # no step on the fence: the count is unambiguous
        assert s.unstart_steps[i] == np.sum((margin < 0) & ~h.burnt[i])
    assert s.unstart_steps[1] > 0 and s.unstart_steps[3] == 0  # M 2.5 does unstart, 3.25 not
    assert h.inlet_margin[1][-1] < 0 < h.inlet_margin[1][0]


# --- 6. faults ---------------------------------------------------------------------------------
def test_fault_effectiveness(combo):
    """Effectiveness fault (0.5 from step 100): r_0 = r̄_0 - 1e-3 k_e fault_ke a after the fault,
    the recursion of 1b (1e-15 m, as there); before the fault the nominal k_e."""
    h, _ = combo
    i = 1
    r_0, lim = _actuator_np(h.u[i], ACT["tau_a"], ACT["rate"], 1, ACT["k_e"],
                            fault_step=FAULT_STEP, fault_ke=0.5)
    np.testing.assert_allclose(h.r_0[i], r_0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(h.rate_limited[i], lim)
    # the fault halves the cowl's deflection at the fault step (a itself is continuous)
    d = R0_NOMINAL - h.r_0[i]
    assert abs(d[FAULT_STEP] / d[FAULT_STEP - 1] - 0.5) < 0.1


def test_fault_stuck(lagged):
    """Stuck cowl from step 100: a is frozen by the actuation of step 100, so the applied r_0 is
    constant (bitwise) from step 100 on while the controller keeps commanding; before, the
    recursion of 1b (delay 0)."""
    h, _ = lagged
    i = 1
    after = h.r_0[i][FAULT_STEP:]
    np.testing.assert_array_equal(after, np.full_like(after, after[0]))
    assert np.ptp(h.u[i][FAULT_STEP:]) > 0.1  # the commands do move
    r_0, _ = _actuator_np(h.u[i], 0.1, 10.0, 0, 0.8, fault_step=FAULT_STEP, stuck=True)
    np.testing.assert_allclose(h.r_0[i], r_0, rtol=0, atol=1e-15)


def test_fault_throat(combo, table):
    """Throat fault (+5 % radius from step 100): the plant at a faulted step is a cold solve with
    PlantMods(throat_scale=1.05**2) at the history's r_0, r_3, the nominal plant before the
    fault. Tolerance _rtol: 1e-6 relative (warm vs cold fixed point) except at the fault step
    itself, where the warm start comes from the unfaulted point and 5 passes leave the residual
    the history reports (~6e-6)."""
    h, _ = combo
    i = 2
    after, before = slice(FAULT_STEP, None), slice(0, FAULT_STEP)
    tol = _rtol(h, i)
    assert tol.max() < 1e-4 and tol[FAULT_STEP + 1:].max() < 1e-5
    o = _direct(h, i, table, plant.PlantMods(throat_scale=jnp.asarray(1.05**2)))
    nominal = _direct(h, i, table)
    for f in ("thrust", "p_t4"):
        _close(getattr(h, f)[i][after], getattr(o, f)[after], tol[after])
        _close(getattr(h, f)[i][before], getattr(nominal, f)[before], tol[before])
    assert np.min(np.abs(nominal.p_t4[after] / h.p_t4[i][after] - 1)) > 1e-3  # it matters


def test_fault_helpers():
    """throat_scale is None without the throat fault, (1 + dr)^2 from the fault step on;
    cowl_input scales k_e a by fault_ke from the fault step on."""
    p = EffectParams(fault_step=10.0, fault_throat=0.05, fault_ke=0.5, k_e=0.8)
    assert fx.throat_scale(EffectsConfig(), p, 12) is None
    cfg = EffectsConfig(faults=("throat", "effectiveness"))
    assert float(fx.throat_scale(cfg, p, 9)) == 1.0
    assert float(fx.throat_scale(cfg, p, 10)) == pytest.approx(1.05**2, rel=1e-15)
    st = fx.DynState(a=jnp.asarray(2.0))
    assert float(fx.cowl_input(cfg, p, st, 9)) == pytest.approx(1.6, rel=1e-15)
    assert float(fx.cowl_input(cfg, p, st, 10)) == pytest.approx(0.8, rel=1e-15)


# --- 7. identity magnitudes --------------------------------------------------------------------
def test_identity_magnitudes_are_quasi_static(base, lagged):
    """Items 2 and 7 in one run's case 0: the fuel lag with beta = 1 (the fuel flow and the
    port growth use beta rdot_qs + 0 rdot_e = rdot_qs exactly) and the actuator with tau_a 0,
    rate inf, delay 0, k_e 1 (the stuck fault never reached) give the thrust of the run with
    both off within 1e-13 relative (observed: bitwise; a + (u - a) may differ from u by one
    ulp, and XLA may fuse the extra terms differently), the applied r_0 and the port within
    1e-15 m."""
    h, b = lagged[0], base[0]
    np.testing.assert_allclose(h.thrust[0], b.thrust[0], rtol=1e-13)
    np.testing.assert_allclose(h.r_0[0], b.r_0[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(h.r_3[0], b.r_3[0], rtol=0, atol=1e-15)
    assert not h.rate_limited[0].any()
    # the lag is felt with beta < 1 (case 2: identity actuator, beta 0.2)
    assert np.max(np.abs(h.thrust[2] / b.thrust[2] - 1)) > 1e-4


# --- 8. bad configuration ----------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(bounds="x"), dict(faults=("bogus",)),
                                dict(sensor_delay=(0, 1)), dict(knots=1),
                                dict(actuator_delay=-1), dict(sensor_delay=(0, -1, 0))])
def test_bad_config(kw):
    with pytest.raises(ValueError):
        EffectsConfig(**kw)


def test_bad_effect_param():
    with pytest.raises(TypeError, match="bogus"):
        make_effect_params(2, bogus=1)
    p = make_effect_params(2, tau_a=0.1, noise=(0.01, 0.0, 0.02))
    assert p.tau_a.shape == (2,) and p.noise.shape == (2, 3) and p.rate.shape == (2,)
