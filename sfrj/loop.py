"""The closed loop: quasi-static plant + controller, ``lax.scan`` over steps, ``vmap`` over cases.

Per step k (dmac.md §3, Variant A; product.md §4: dt = 0.05 s):

1. the cowl is at r_0 = r̄_0 - 0.001 m * u_{k-1} (u_{-1} = 0); the plant is solved at (r_0, r_3)
   (warm-started from the previous step's fixed point);
2. xi_k = normalized [p_t4, X_CO, thrust] (symmetric min-max with fixed bounds);
3. k >= 1: RLS update with the regressor [xi_{k-1}; u_{k-1} (applied); (1 if affine)];
4. LQI gain from the identified (A, B) with the acceptance test (keep the last gain): warm
   Hewer steps certified by a Lyapunov test, SDA-30 where no certificate holds (dmac.md §11);
5. u_k = K_xi xi_k + K_q q_k + v_k, clipped to the cowl travel; q_{k+1} = q_k + (r_k - y_k);
6. the port grows, r_3 += rdot dt (the paper's Eq. 3 has '-': sign erratum), until burnout at
   r_3,max, after which the case's outputs are masked (NaN thrust).

Every per-case quantity (plant parameters, command profile, hyperparameters, key) is a batched
leaf of :class:`CaseInputs`; every shape- or branch-setting option is a static field of
:class:`LoopConfig`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import control, plant
from .params import (
    R0_MAX,
    R0_MIN,
    R0_NOMINAL,
    R3_INITIAL,
    R3_MAX,
    U_MAX,
    U_MIN,
    U_SCALE,
    PlantConfig,
    PlantParams,
    make_params,
)

#: output map: y = C xi is the (normalized) thrust, the third measured state [paper]
C_OUT = jnp.array([[0.0, 0.0, 1.0]])
N_XI = 3


@dataclass(frozen=True)
class ControllerConfig:
    """Static controller options (presets in :data:`PRESETS`).

    Attributes
    ----------
    kind : 'dmac' or 'pi'
    sign_guard : accept a DMAC gain only if the identified DC gain is negative (dT/du < 0 is
        known a priori: a larger u closes the cowl) [ours, dmac.md §5]
    centred_bounds : centre the min-max normalization on the first measurement (k = 0, cowl at
        nominal), keeping the envelope's widths [ours, dmac.md §10]; else the envelope's range
    affine : regressor [xi; u; 1] instead of the paper's [xi; u] [ours]
    kq_init : initial integral gain K_q (the paper: 0, i.e. K = 0 before the first model)
    anti_windup : conditional integration while u saturates [ours]
    timing : 'paper' (Variant A: the gain from data through k is used at k) or 'delayed'
        (Variant B, the group's code v11: the gain used at k is from data through k-1)
    noise_variance : read sigma_v as a variance (the paper's N(0, sigma_v I)); default: std
    sda_iters : SDA doublings (dmac.md §6.3: 30)
    gain : 'hewer' (warm Hewer steps with a Lyapunov certificate, SDA-30 fallback, dmac.md §11;
        the default), 'sda' (SDA-30 with the acceptance test at every step: the reference) or
        'none' (no gain is ever computed: K stays at its initial value; the benchmark's floor,
        plant + table + RLS without the gain)
    pi_kp, pi_ki : the PI baseline's gains on the normalized error (kind == 'pi')
    """

    kind: str = "dmac"
    sign_guard: bool = False
    centred_bounds: bool = False
    affine: bool = False
    kq_init: float = 0.0
    anti_windup: bool = False
    timing: str = "paper"
    noise_variance: bool = False
    sda_iters: int = 30
    gain: str = "hewer"
    pi_kp: float = 0.0
    pi_ki: float = 0.0

    def __post_init__(self):
        if self.kind not in ("dmac", "pi"):
            raise ValueError(f"controller kind must be 'dmac' or 'pi', got {self.kind!r}")
        if self.timing not in ("paper", "delayed"):
            raise ValueError(f"timing must be 'paper' or 'delayed', got {self.timing!r}")
        if self.gain not in ("hewer", "sda", "none"):
            raise ValueError(f"gain must be 'hewer', 'sda' or 'none', got {self.gain!r}")


#: The PI baseline, tuned once at the nominal 30 km point (benchmarks/tune_pi.py): the plant is
#: quasi-static with normalized slope g ~ -0.17 per unit u, so u_k = kp e_k + ki q_{k+1} with
#: these gains places the loop's poles near 0.4 (about 6 steps to 1 %).
PI_KP, PI_KI = -1.5, -2.0

PRESETS: dict[str, ControllerConfig] = {
    # exactly the paper (dmac.md §8): range bounds, [xi; u], K = 0 until the first accepted gain,
    # no guard, no anti-windup; u clipped to the cowl travel (dmac.md §8.6); sigma_v a variance
    # (the paper's N(0, sigma_v I)) and the SDA-30 reference gain (README: paper vs model)
    "dmac-paper": ControllerConfig(kind="dmac", noise_variance=True, gain="sda"),
    # the project's default: guard + known-sign starting integral gain + centred bounds +
    # anti-windup (evidence: dmac.md §10 and the rates in the campaigns' notes)
    "dmac": ControllerConfig(kind="dmac", sign_guard=True, centred_bounds=True, kq_init=-1.0,
                             anti_windup=True),
    "pi": ControllerConfig(kind="pi", anti_windup=True, pi_kp=PI_KP, pi_ki=PI_KI),
}


@dataclass(frozen=True)
class LoopConfig:
    """Static options of a closed-loop run."""

    n_steps: int = 1000
    dt: float = 0.05  # [s] controller sample time
    controller: ControllerConfig = field(default_factory=lambda: PRESETS["dmac"])
    plant: PlantConfig = field(default_factory=PlantConfig)
    warm_iters: int = 5  # p_4 fixed-point passes per step, warm-started (test_plant: 1e-8)

    def with_controller(self, name_or_cfg) -> LoopConfig:
        cfg = PRESETS[name_or_cfg] if isinstance(name_or_cfg, str) else name_or_cfg
        return replace(self, controller=cfg)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CaseInputs:
    """One case (or, with a leading batch axis on every leaf, a batch of cases)."""

    params: PlantParams
    command: jax.Array  # [n_steps] thrust command [N]
    lam: jax.Array  # RLS forgetting factor
    R_theta: jax.Array  # RLS regularization (P_0 = I / R_theta)
    R_1: jax.Array  # LQI state weight (R_1 I_4)
    R_2: jax.Array  # LQI input weight
    sigma_v: jax.Array  # excitation std (or variance, see ControllerConfig.noise_variance)
    seed: jax.Array  # campaign seed
    case_id: jax.Array  # case id: the excitation key derives from (seed, case_id) alone


def make_cases(*, command, altitude=30e3, mach=3.25, alpha=4.44e-7, eta_c=0.75, lam=0.999,
               R_theta=1e2, R_1=1.0, R_2=1.0, sigma_v=1e-3, seed=0, case_id=None) -> CaseInputs:
    """A batch of cases from broadcastable per-case values; ``command`` is [n_cases, n_steps]
    (or [n_steps], shared)."""
    command = np.atleast_2d(np.asarray(command, float))
    scal = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, float)) for x in
                                 (altitude, mach, alpha, eta_c, lam, R_theta, R_1, R_2, sigma_v)))
    n = max(command.shape[0], scal[0].shape[0], 0 if case_id is None else np.size(case_id))
    scal = [np.broadcast_to(x, (n,)) for x in scal]
    command = np.broadcast_to(command, (n, command.shape[1]))
    case_id = np.arange(n) if case_id is None else np.broadcast_to(np.asarray(case_id), (n,))
    seed = np.broadcast_to(np.asarray(seed), (n,))
    altitude, mach, alpha, eta_c, lam, R_theta, R_1, R_2, sigma_v = (jnp.asarray(x) for x in scal)
    return CaseInputs(make_params(altitude, mach, alpha, eta_c), jnp.asarray(command), lam,
                      R_theta, R_1, R_2, sigma_v, jnp.asarray(seed, jnp.uint32),
                      jnp.asarray(case_id, jnp.uint32))


class Bounds(NamedTuple):
    lo: jax.Array  # [3] p_t4 [Pa], X_CO, thrust [N]
    hi: jax.Array


def envelope_bounds(params: PlantParams, eq, pcfg: PlantConfig) -> Bounds:
    """Fixed a-priori min-max bounds of [p_t4, X_CO, thrust]: the plant at the case's altitude
    and Mach with *nominal* alpha and eta_c (the controller does not know the true values), over
    the cowl travel x burn corners (dmac.md §2: never running min/max)."""
    nominal = make_params(params.altitude, params.mach, 4.44e-7, 0.75, params.T_t0_override)
    r0 = jnp.array([R0_MIN, R0_MIN, R0_MAX, R0_MAX])
    r3 = jnp.array([R3_INITIAL, R3_MAX, R3_INITIAL, R3_MAX])
    o = plant.solve(nominal, r0, r3, eq, pcfg)
    y = jnp.stack([o.p_t4, o.X_CO, o.thrust])  # [3, 4]
    return Bounds(y.min(axis=1), y.max(axis=1))


def normalize(y, b: Bounds):
    """Symmetric min-max to [-1, 1] [paper]."""
    return 2.0 * (y - b.lo) / (b.hi - b.lo) - 1.0


class Carry(NamedTuple):
    guess: plant.PlantGuess
    r_3: jax.Array
    burnt: jax.Array
    Theta: jax.Array
    P: jax.Array
    K: jax.Array  # [1, 4]
    q: jax.Array
    xi_prev: jax.Array
    u_prev: jax.Array
    g_ref: jax.Array  # DC gain at which K was last accepted (NaN before): Hewer's warm start


class StepOut(NamedTuple):
    """Per-step outputs (the histories of product.md §5)."""

    thrust: jax.Array
    command: jax.Array
    u: jax.Array
    r_0: jax.Array
    r_3: jax.Array
    p_t4: jax.Array
    X_CO: jax.Array
    phi_G: jax.Array
    gain_accepted: jax.Array
    z: jax.Array  # normalized tracking error r_n - y_n
    K: jax.Array  # [4]
    Theta: jax.Array  # [3, n_reg]
    dc_gain: jax.Array
    clamped: jax.Array
    residual: jax.Array
    burnt: jax.Array


class RunSummary(NamedTuple):
    bounds_lo: jax.Array
    bounds_hi: jax.Array
    table_clamped_steps: jax.Array
    max_residual: jax.Array
    burnout_step: jax.Array  # -1 if none


class _Const(NamedTuple):
    """Per-case constants of a run (a leading case axis inside :func:`simulate`)."""

    params: PlantParams
    bounds: Bounds
    lam: jax.Array
    Q: jax.Array  # [4, 4] LQI state weight R_1 I
    R: jax.Array  # [1, 1] LQI input weight R_2


def _init_case(case: CaseInputs, cfg: LoopConfig, eq):
    """Bounds, cold start at k = 0, excitation stream and initial carry of ONE case."""
    ccfg, pcfg = cfg.controller, cfg.plant
    n_reg = N_XI + 1 + int(ccfg.affine)
    pr = case.params
    bounds = envelope_bounds(pr, eq, pcfg)
    first = plant.solve(pr, R0_NOMINAL, R3_INITIAL, eq, pcfg)  # cold start at k = 0
    if ccfg.centred_bounds:
        x0 = jnp.stack([first.p_t4, first.X_CO, first.thrust])
        half = 0.5 * (bounds.hi - bounds.lo)
        bounds = Bounds(x0 - half, x0 + half)
    key = jax.random.fold_in(jax.random.PRNGKey(case.seed), case.case_id)
    std = jnp.sqrt(case.sigma_v) if ccfg.noise_variance else case.sigma_v
    noise = std * jax.random.normal(key, (cfg.n_steps,))
    Theta0, P0 = control.rls_init(N_XI, n_reg, case.R_theta)
    Q = case.R_1 * jnp.eye(N_XI + 1)
    R = jnp.reshape(case.R_2, (1, 1))
    K0 = jnp.zeros((1, N_XI + 1)).at[0, N_XI].set(ccfg.kq_init)
    carry0 = Carry(first.guess, jnp.asarray(R3_INITIAL), jnp.asarray(False), Theta0, P0, K0,
                   jnp.asarray(0.0), jnp.zeros(N_XI), jnp.asarray(0.0), jnp.asarray(jnp.nan))
    return _Const(pr, bounds, case.lam, Q, R), carry0, noise


class _Measured(NamedTuple):
    o: plant.PlantOutput
    r_0: jax.Array
    xi: jax.Array
    e: jax.Array
    Theta: jax.Array
    P: jax.Array


def _measure(k, cst: _Const, c: Carry, cmd, cfg: LoopConfig, eq) -> _Measured:
    """Steps 1-3 of ONE case: plant at the applied cowl, normalized state, RLS update."""
    ccfg = cfg.controller
    r_0 = R0_NOMINAL - U_SCALE * c.u_prev
    o = plant.solve(cst.params, r_0, c.r_3, eq, cfg.plant, guess=c.guess, n_iter=cfg.warm_iters)
    y = jnp.stack([o.p_t4, o.X_CO, o.thrust])
    xi = normalize(y, cst.bounds)
    t_lo, t_hi = cst.bounds.lo[2], cst.bounds.hi[2]
    r_n = 2.0 * (cmd - t_lo) / (t_hi - t_lo) - 1.0
    e = r_n - xi[2]  # z_k = r_k - y_k
    Theta, P = c.Theta, c.P
    if ccfg.kind == "dmac":
        parts = [c.xi_prev, jnp.reshape(c.u_prev, (1,))] + ([jnp.ones(1)] if ccfg.affine else [])
        Th_new, P_new = control.rls_update(c.Theta, c.P, jnp.concatenate(parts), xi, cst.lam)
        upd = k >= 1
        Theta = jnp.where(upd, Th_new, c.Theta)
        P = jnp.where(upd, P_new, c.P)
    return _Measured(o, r_0, xi, e, Theta, P)


def _act(cst: _Const, c: Carry, m: _Measured, K_next, accepted, dcg, g_ref, cmd, v,
         cfg: LoopConfig):
    """Steps 5-6 of ONE case: control law, integrator, port growth; the step's outputs."""
    ccfg = cfg.controller
    o, xi, e = m.o, m.xi, m.e
    if ccfg.kind == "dmac":
        # Variant A uses the fresh gain now; Variant B uses the carried one (from k-1)
        K_use = K_next if ccfg.timing == "paper" else c.K
        u_raw = K_use[0, :N_XI] @ xi + K_use[0, N_XI] * c.q + v
        kq = K_use[0, N_XI]
        K_out = K_use[0]
    else:
        u_raw = ccfg.pi_kp * e + ccfg.pi_ki * (c.q + e) + v
        kq = jnp.asarray(ccfg.pi_ki)
        K_out = jnp.array([0.0, 0.0, 0.0, ccfg.pi_ki])
    u = jnp.clip(u_raw, U_MIN, U_MAX)
    if ccfg.anti_windup:
        # conditional integration: freeze q while saturated and the error would push further
        # into the limit (u moves by kq * e when q grows by e)
        windup = (u != u_raw) & ((u_raw - u) * kq * e > 0)
        q_next = jnp.where(windup, c.q, c.q + e)
    else:
        q_next = c.q + e
    # port growth (Eq. 3 with the sign erratum fixed), burnout at r_3,max
    r_3_next = jnp.minimum(c.r_3 + o.rdot * cfg.dt, R3_MAX)
    burnt_now = c.burnt
    burnt_next = c.burnt | (c.r_3 + o.rdot * cfg.dt >= R3_MAX)
    nan = jnp.nan
    out = StepOut(
        thrust=jnp.where(burnt_now, nan, o.thrust), command=cmd, u=u, r_0=m.r_0, r_3=c.r_3,
        p_t4=o.p_t4, X_CO=o.X_CO, phi_G=o.phi_G, gain_accepted=accepted, z=e, K=K_out,
        Theta=m.Theta, dc_gain=dcg, clamped=o.clamped & ~burnt_now,
        residual=jnp.where(burnt_now, 0.0, o.residual), burnt=burnt_now,
    )
    c_next = Carry(o.guess, r_3_next, burnt_next, m.Theta, m.P, K_next, q_next, xi, u, g_ref)
    return c_next, out


def _gain(cst: _Const, c: Carry, Theta, cfg: LoopConfig):
    """Step 4 for the whole BATCH: ``(K_next, accepted, dc_gain, g_ref)`` per case.

    ``gain='hewer'`` (default): :func:`sfrj.control.hewer_gain`, warm Hewer steps with a
    Lyapunov certificate and an SDA-30 fallback (dmac.md §11); ``gain='sda'``: SDA-30 with the
    acceptance test for every case at every step (dmac.md §5-6, the reference).
    """
    ccfg = cfg.controller
    if ccfg.gain == "sda":
        g = jax.vmap(lambda th, q, r, k: control.dmac_gain(
            th, C_OUT, q, r, k, n_xi=N_XI, sign_guard=ccfg.sign_guard, iters=ccfg.sda_iters))(
            Theta, cst.Q, cst.R, c.K)
        g_ref = jnp.where(g.accepted, g.dc_gain, c.g_ref)
    else:
        g, g_ref = control.hewer_gain(Theta, C_OUT, cst.Q, cst.R, c.K, c.g_ref, n_xi=N_XI,
                                      sign_guard=ccfg.sign_guard, iters=ccfg.sda_iters)
    return g.K, g.accepted, g.dc_gain, g_ref


def _summary(hist: StepOut, bounds: Bounds) -> RunSummary:
    burn_idx = jnp.argmax(hist.burnt)
    return RunSummary(
        bounds.lo, bounds.hi, jnp.sum(hist.clamped), jnp.max(hist.residual),
        jnp.where(jnp.any(hist.burnt), burn_idx, -1),
    )


def _simulate(cases: CaseInputs, cfg: LoopConfig, eq):
    ccfg = cfg.controller
    cst, carry0, noise = jax.vmap(_init_case, in_axes=(0, None, None))(cases, cfg, eq)
    measure = jax.vmap(lambda k, s, c, cmd: _measure(k, s, c, cmd, cfg, eq),
                       in_axes=(None, 0, 0, 0))
    act = jax.vmap(lambda s, c, m, K, a, d, g, cmd, v: _act(s, c, m, K, a, d, g, cmd, v, cfg))

    def step(c: Carry, inp):
        k, cmd, v = inp
        m = measure(k, cst, c, cmd)
        if ccfg.kind == "dmac" and ccfg.gain != "none":
            K_next, accepted, dcg, g_ref = _gain(cst, c, m.Theta, cfg)
        else:
            n = cmd.shape[0]
            K_next, accepted, dcg, g_ref = c.K, jnp.zeros(n, bool), jnp.full(n, jnp.nan), c.g_ref
        return act(cst, c, m, K_next, accepted, dcg, g_ref, cmd, v)

    ks = jnp.arange(cfg.n_steps)
    _, hist = jax.lax.scan(step, carry0, (ks, cases.command.T, noise.T))
    hist = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), hist)  # [case, step, ...]
    return hist, jax.vmap(_summary)(hist, cst.bounds)


#: smallest batch per device: XLA rounds batches of 1-2 cases differently (at 1e-13 N), so a
#: case's numbers are bitwise independent of its batch only from 4 cases up (the campaign engine
#: pads smaller batches to this size)
MIN_SHARD = 4


def shard_count(n_cases: int) -> int:
    """Devices :func:`simulate` splits a batch of ``n_cases`` over: the most devices ``d`` of the
    default backend with ``n_cases % d == 0`` and at least :data:`MIN_SHARD` cases each."""
    d = jax.device_count()
    while d > 1 and (n_cases % d or n_cases // d < MIN_SHARD):
        d -= 1
    return d


def preferred_batch(n_cases: int) -> int:
    """The batch size to pad ``n_cases`` to (by repeating a case): at least :data:`MIN_SHARD`
    and, from ``MIN_SHARD`` cases per device up, a multiple of the device count, so that
    :func:`simulate` uses every device."""
    n = max(int(n_cases), MIN_SHARD)
    d = jax.device_count()
    if d > 1 and n >= MIN_SHARD * d:
        n = -(-n // d) * d
    return n


@functools.partial(jax.jit, static_argnames=("cfg",))
def simulate(cases: CaseInputs, cfg: LoopConfig, eq):
    """Run a batch of cases (every leaf of ``cases`` with a leading case axis) in one compiled
    call: a ``lax.scan`` over steps whose body works on the whole batch (the plant, RLS and
    control law ``vmap``-ped over cases; the gain batched, see :func:`_gain`).

    The batch is split over the default backend's devices where it divides evenly
    (:func:`shard_count`; ``shard_map``, each device an independent copy of the loop on its
    cases: on CPU one device per core, see :mod:`sfrj`). A case's results depend on its own
    inputs only, never on the other cases of the batch nor on the split
    (tests/test_perf_equivalence.py checks a case alone against the same case in a batch, and
    the split against one device, bitwise).
    """
    d = shard_count(cases.command.shape[0])
    if d == 1:
        return _simulate(cases, cfg, eq)
    from jax.sharding import Mesh, PartitionSpec

    mesh = Mesh(np.array(jax.devices()[:d]), ("cases",))
    split = jax.tree_util.tree_map(lambda _: PartitionSpec("cases"), cases)
    run = jax.shard_map(lambda c, e: _simulate(c, cfg, e), mesh=mesh,
                        in_specs=(split, PartitionSpec()), out_specs=PartitionSpec("cases"),
                        check_vma=False)
    return run(cases, eq)


def simulate_one(case: CaseInputs, cfg: LoopConfig, eq):
    """Run one case (leaves without the case axis); returns (StepOut with a leading step axis,
    RunSummary)."""
    batch = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], case)
    hist, summ = simulate(batch, cfg, eq)
    return jax.tree_util.tree_map(lambda a: a[0], (hist, summ))
