"""The quasi-static SFRJ plant: one operating point per call (docs/physics.md §6).

``solve(params, r_0, r_3, eq, config, guess)`` returns every station quantity and the residual of
the p_4 fixed point. Pure JAX: jit-able and vmap-able over params, r_0, r_3 and the guess; the
equilibrium model ``eq`` (protocol of :mod:`sfrj.physics.equilibrium`) is passed in, so the same code runs
on the tabulated surrogate and on direct Cantera.

Choked closure (default, §6.1): fixed point on the scalar p_4 (T_2 and p_t2 carried along):
rdot(p_4) -> mdot_f, phi_G -> HP equilibrium(T_2, p_4) -> T_4 -> M_4 (area ratio) -> T_t4 ->
p_t4 (choke) -> p_4 = p_t4 / (1 + (g-1)/2 M_4^2)^(g/(g-1)); then p_t2 = p_t4 + dp_t(Eq. 2) ->
M_2, T_2. Contraction ~0.06-0.11, so a fixed iteration count is used (no data-dependent loop
under ``jit``) and the final relative residual is reported.

Paper closure (§6.2): p_t2 = pi_2(r_0) p_t0, p_t4 = p_t2 - dp_t (feed-forward); the loop is on
p_4 <-> M_4 (continuity in A_4) <-> phi_G.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import atmosphere, combustor, grain, inlet, nozzle
from .gasdyn import total_to_static_T
from .params import (
    N_NEWTON_COLD,
    R0_MAX,
    R0_MIN,
    R3_INITIAL,
    R3_MAX,
    R_2,
    PlantConfig,
    PlantParams,
)

A_2 = jnp.pi * R_2**2


class PlantGuess(NamedTuple):
    """Iteration state of the p_4 fixed point (warm start from the previous step)."""

    p_4: jax.Array
    T_2: jax.Array
    p_t2: jax.Array
    M_4: jax.Array
    M_2: jax.Array  # isolator exit: warm start of its Newton inversion
    M_3: jax.Array  # port entrance (friction loss): warm start of its Newton inversion


class PlantMods(NamedTuple):
    """Departures from the quasi-static plant for one call (docs/dynamics.md); None = off.

    Attributes
    ----------
    rdot_e : effective (thermally lagged) regression rate [m/s]: the fuel flow then comes from
        ``beta rdot_qs + (1 - beta) rdot_e`` (fuel thermal lag, E3)
    beta : share of the regression that responds at once [-] (with ``rdot_e``)
    throat_scale : throat-area factor [-] (a throat-area fault, E5)
    """

    rdot_e: jax.Array | None = None
    beta: jax.Array | None = None
    throat_scale: jax.Array | None = None


class PlantOutput(NamedTuple):
    """One quasi-static operating point (SI units)."""

    thrust: jax.Array  # [N]
    mdot_air: jax.Array  # [kg/s]
    mdot_f: jax.Array  # [kg/s]
    f: jax.Array  # fuel/air mass ratio [-]
    phi_G: jax.Array  # [-]
    rdot: jax.Array  # [m/s] quasi-static regression rate at this point
    p_4: jax.Array  # [Pa]
    p_t4: jax.Array  # [Pa]
    p_t2: jax.Array  # [Pa]
    M_2: jax.Array
    T_2: jax.Array  # [K]
    T_t2: jax.Array  # [K]
    T_eq: jax.Array  # [K]
    T_4: jax.Array  # [K]
    T_t4: jax.Array  # [K]
    M_4: jax.Array
    gamma_4: jax.Array
    R_4: jax.Array  # [J/(kg K)]
    X_CO: jax.Array
    u_e: jax.Array  # [m/s]
    u_0: jax.Array  # [m/s]
    p_0: jax.Array  # [Pa]
    T_0: jax.Array  # [K]
    rho_0: jax.Array  # [kg/m^3]
    p_t0: jax.Array  # [Pa]
    T_t0: jax.Array  # [K]
    dp_t_friction: jax.Array  # [Pa]
    inlet_margin: jax.Array  # 1 - p_t2/(pi_crit p_t0), diagnostic only
    residual: jax.Array  # relative change of p_4 in the last fixed-point pass
    clamped: jax.Array  # bool: the equilibrium query left the model's domain
    guess: PlantGuess  # warm start for the next call
    rdot_fuel: jax.Array | None = None  # [m/s] the regression the fuel flow used (fuel lag only)


def cold_guess(params: PlantParams, fs: atmosphere.Freestream | None = None) -> PlantGuess:
    """Initial guess (docs/physics.md §6.1 step 2): p_4 = 0.35 p_t0, M_2 = 0.40, M_4 = 0.3 (and the
    Newton starts M_2 = 0.40, M_3 = 0.3)."""
    fs = atmosphere.freestream(params.altitude, params.mach, params.T_t0_override) if fs is None \
        else fs
    T_2 = fs.T_t0 / total_to_static_T(0.40, atmosphere.GAMMA_AIR)
    M = jnp.full_like(T_2, 0.3)
    return PlantGuess(0.35 * fs.p_t0, T_2, 0.35 * fs.p_t0 * 1.07, M, jnp.full_like(T_2, 0.4), M)


def solve(params: PlantParams, r_0, r_3, eq, config: PlantConfig = PlantConfig(),
          guess: PlantGuess | None = None, n_iter: int | None = None,
          mods: PlantMods | None = None) -> PlantOutput:
    """Solve the quasi-static plant at cowl radius ``r_0`` [m] and port radius ``r_3`` [m].

    Parameters
    ----------
    params : PlantParams (altitude [m], mach, alpha, eta_c, T_t0_override [K])
    r_0, r_3 : cowl and port radius [m]
    eq : equilibrium model (``lookup`` and ``f_stoich``)
    config : static options (closure, nozzle efficiency, iteration counts)
    guess : warm start (``PlantOutput.guess`` of a previous call); cold start if None
    n_iter : fixed-point passes (default ``config.n_iter``; 3-4 suffice warm-started)
    mods : departures from the quasi-static plant (:class:`PlantMods`); None: the paper's plant
    """
    n_iter = config.n_iter if n_iter is None else n_iter
    nn = config.n_newton
    mods = PlantMods() if mods is None else mods
    lagged = mods.rdot_e is not None
    ts = mods.throat_scale
    fs = atmosphere.freestream(params.altitude, params.mach, params.T_t0_override)
    T_t2 = fs.T_t0  # adiabatic inlet
    mdot_a = inlet.mdot_air(fs.rho_0, fs.u_0, r_0)
    G_a = mdot_a / (jnp.pi * r_3**2)
    g = cold_guess(params, fs) if guess is None else guess
    shape = jnp.broadcast_shapes(jnp.shape(mdot_a), jnp.shape(G_a), jnp.shape(params.alpha),
                                 jnp.shape(params.eta_c), *(jnp.shape(x) for x in g))
    g = PlantGuess(*(jnp.broadcast_to(x, shape) for x in g))
    # invariants of the fixed point, computed once (not once per pass)
    rdot_coef = grain.regression_coefficient(params.alpha, G_a, T_t2)
    paper = config.closure == "paper"
    if paper:
        # feed-forward: the inlet fixes p_t2, M_2, T_2 and, through Eq. 2, p_t4 (cold Newton
        # starts, once per solve)
        p_t2_ff = inlet.paper_recovery(r_0) * fs.p_t0
        M_2_ff, T_2_ff, _ = inlet.isolator_exit(mdot_a, T_t2, p_t2_ff, A_2, N_NEWTON_COLD)
        M_3_ff, dp_ff = grain.port_entrance(mdot_a, T_t2, p_t2_ff, r_3, N_NEWTON_COLD)
        p_t4_ff = p_t2_ff - dp_ff
        g = g._replace(T_2=T_2_ff, p_t2=p_t2_ff, M_2=M_2_ff, M_3=M_3_ff)

    def evaluate(g: PlantGuess):
        # every Newton inversion is warm-started from the previous pass (or step): g.M_*
        p_4, T_2, p_t2 = g.p_4, g.T_2, g.p_t2
        rdot = grain.regression_from_coefficient(rdot_coef, p_4)
        # fuel thermal lag (E3): only the share beta of the regression responds at once
        rdot_fuel = mods.beta * rdot + (1.0 - mods.beta) * mods.rdot_e if lagged else rdot
        mdot_f = grain.fuel_flow(rdot_fuel, r_3)
        f = mdot_f / mdot_a
        phi_G = f / eq.f_stoich
        st = eq.lookup(phi_G, T_2, p_4)
        T_4 = combustor.T_4_from_eta(T_2, st.T_eq, params.eta_c)
        mdot_4 = mdot_a + mdot_f
        if paper:
            p_t4 = p_t4_ff
            # two passes: T_t4 depends on M_4 (docs/physics.md §5, paper closure)
            M_4 = g.M_4
            for _ in range(2):
                T_t4 = T_4 * total_to_static_T(M_4, st.gamma)
                M_4 = inlet.mach_from_continuity(mdot_4, T_t4, p_t4, combustor.A_4, st.gamma,
                                                 st.R, nn, M_init=M_4)
            T_t4 = T_4 * total_to_static_T(M_4, st.gamma)
            dp = dp_ff
            p_t2_new, M_2, T_2_new, M_3 = p_t2_ff, M_2_ff, T_2_ff, M_3_ff
        else:
            M_4, Gamma = combustor.choked_state(st.gamma, nn, M_init=g.M_4, throat_scale=ts)
            T_t4 = T_4 * total_to_static_T(M_4, st.gamma)
            p_t4 = combustor.p_t4_choked(mdot_4, st.R, T_t4, st.gamma, Gamma, throat_scale=ts)
            M_3, dp = grain.port_entrance(mdot_a, T_t2, p_t2, r_3, nn, M_init=g.M_3)
            p_t2_new = p_t4 + dp
            M_2, T_2_new, _ = inlet.isolator_exit(mdot_a, T_t2, p_t2_new, A_2, nn, M_init=g.M_2)
        p_4_new = combustor.static_from_total_p(p_t4, M_4, st.gamma)
        new = PlantGuess(p_4_new, T_2_new, p_t2_new, M_4, M_2, M_3)
        return new, (rdot, rdot_fuel, mdot_f, f, phi_G, st, T_4, T_t4, p_t4, M_2, dp)

    # rolled fixed-point loop (fori_loop, not Python unrolling): small graph, fast compile
    g = jax.lax.fori_loop(0, n_iter - 1, lambda _, g: evaluate(g)[0], g)
    new, (rdot, rdot_fuel, mdot_f, f, phi_G, st, T_4, T_t4, p_t4, M_2, dp) = evaluate(g)
    residual = jnp.abs(new.p_4 - g.p_4) / g.p_4
    u_e = nozzle.exit_velocity(st.gamma, st.R, T_t4, p_t4, fs.p_0, config.nozzle_eff)
    F = nozzle.thrust(mdot_a, f, u_e, fs.u_0)
    margin = 1.0 - new.p_t2 / (inlet.pi_crit(params.mach) * fs.p_t0)
    return PlantOutput(
        thrust=F, mdot_air=mdot_a, mdot_f=mdot_f, f=f, phi_G=phi_G, rdot=rdot, p_4=g.p_4,
        p_t4=p_t4, p_t2=new.p_t2, M_2=M_2, T_2=g.T_2, T_t2=T_t2, T_eq=st.T_eq, T_4=T_4,
        T_t4=T_t4, M_4=new.M_4, gamma_4=st.gamma, R_4=st.R, X_CO=st.X_CO, u_e=u_e,
        u_0=fs.u_0, p_0=fs.p_0, T_0=fs.T_0, rho_0=fs.rho_0, p_t0=fs.p_t0, T_t0=fs.T_t0,
        dp_t_friction=dp, inlet_margin=margin, residual=residual, clamped=st.clamped,
        guess=new, rdot_fuel=rdot_fuel if lagged else None,
    )


def thrust_range(params: PlantParams, eq, r_3_values=(R3_INITIAL, R3_MAX),
                 config: PlantConfig = PlantConfig()):
    """Reachable thrust [N] over the cowl travel at each port radius in ``r_3_values``.

    Returns ``(F_min, F_max)`` arrays of shape ``(len(r_3_values),) + params shape``: thrust is
    monotone increasing in r_0 (tested), so the travel's ends bound it.
    """
    r3 = jnp.asarray(r_3_values, jnp.float64)
    r3 = r3.reshape(r3.shape + (1,) * jnp.ndim(params.altitude))
    lo = solve(params, R0_MIN, r3, eq, config).thrust
    hi = solve(params, R0_MAX, r3, eq, config).thrust
    return lo, hi


def envelope(params: PlantParams, eq, config: PlantConfig = PlantConfig(), n_r3: int = 5):
    """Thrust range [N] over the cowl travel and the whole burn (r_3 from 59.2 to 68.6 mm).

    The union over the burn: ``(min over r_3 of F(r0_min), max over r_3 of F(r0_max))``.
    """
    lo, hi = thrust_range(params, eq, jnp.linspace(R3_INITIAL, R3_MAX, n_r3), config)
    return lo.min(axis=0), hi.max(axis=0)
