"""The quasi-static plant against the golden values of docs/physics.md §2 and §9 (direct Cantera).

Tolerances: the issue's (1 % for the cruise point, 1.5 % for the tables); in practice the plant
reproduces the independent prototype to < 0.05 %, so a broken equation fails by far.
"""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sfrj.physics import atmosphere, plant
from sfrj.physics import params as P


@pytest.mark.parametrize(
    "z_km, T, p, rho, a",
    [(23, 219.567, 3466.87, 5.5006e-2, 297.05), (30, 226.509, 1197.03, 1.84102e-2, 301.71),
     (36, 239.282, 498.52, 7.2579e-3, 310.10)],
)
def test_us76(z_km, T, p, rho, a):
    atm = atmosphere.us76(z_km * 1e3)
    # 1e-5: the table's printed digits (6 significant) are the limit of the comparison
    assert float(atm.T) == pytest.approx(T, rel=1e-5)
    assert float(atm.p) == pytest.approx(p, rel=1e-5)
    assert float(atm.rho) == pytest.approx(rho, rel=1e-4)  # 5 printed digits
    assert float(atm.a) == pytest.approx(a, rel=2e-5)


def test_us76_layers_continuous():
    """p and T are continuous across the layer bases (a wrong base pressure would jump)."""
    for H in atmosphere.H_B[1:]:
        z = H * atmosphere.R_EARTH / (atmosphere.R_EARTH - H)  # geometric altitude of the base
        lo, hi = atmosphere.us76(z - 1e-3), atmosphere.us76(z + 1e-3)
        assert float(lo.p) == pytest.approx(float(hi.p), rel=1e-6)
        assert float(lo.T) == pytest.approx(float(hi.T), rel=1e-6)


def test_table1_freestream():
    fs = atmosphere.freestream(30e3, 3.25)
    assert abs(float(fs.p_t0) - 63677.9) < 1.0
    assert abs(float(fs.T_t0) - 705.0) < 0.1  # not the paper's 748.6 K (erratum, physics §2)
    assert float(fs.u_0) == pytest.approx(980.55, abs=0.02)
    over = atmosphere.freestream(30e3, 3.25, 748.6)
    assert float(over.T_t0) == 748.6 and float(over.p_t0) == pytest.approx(float(fs.p_t0))


def test_cruise_point(cantera_eq):
    o = plant.solve(P.make_params(), P.R0_NOMINAL, P.R3_INITIAL, cantera_eq)
    assert float(o.thrust) == pytest.approx(103.1, rel=0.01)
    assert float(o.phi_G) == pytest.approx(0.827, rel=0.01)
    assert float(o.p_t4) == pytest.approx(24.74e3, rel=0.01)
    # the nominal state of docs/physics.md §9.1 (tighter: these are printed to 3-4 digits)
    assert float(o.T_2) == pytest.approx(683, abs=1.0)
    assert float(o.M_2) == pytest.approx(0.401, abs=1e-3)
    assert float(o.p_t2 / o.p_t0) == pytest.approx(0.389, abs=1e-3)
    assert float(o.T_eq) == pytest.approx(2362, abs=2)
    assert float(o.T_4) == pytest.approx(1942, abs=2)
    assert float(o.T_t4) == pytest.approx(1971, abs=2)
    assert float(o.M_4) == pytest.approx(0.338, abs=1e-3)
    assert float(o.u_e) == pytest.approx(1523, abs=2)
    assert float(o.inlet_margin) == pytest.approx(0.50, abs=0.01)
    assert float(o.rdot) == pytest.approx(0.0576e-3, rel=0.01)
    assert float(o.dp_t_friction) == pytest.approx(19, abs=1.0)  # Eq. 2 literally (with /4)


# docs/physics.md §9.1: r0 [mm], phi (r3 59.2), p_4 [kPa], p_t4 [kPa], F (59.2), F (68.6)
TABLE_91 = [
    (47.88, 0.888, 18.63, 20.01, 79.5, 81.0),
    (49.78, 0.866, 20.05, 21.54, 87.1, 88.7),
    (51.68, 0.846, 21.52, 23.11, 94.9, 96.7),
    (53.58, 0.827, 23.03, 24.74, 103.1, 105.0),
    (55.48, 0.809, 24.58, 26.41, 111.4, 113.6),
    (57.38, 0.791, 26.18, 28.12, 120.0, 122.4),
    (59.28, 0.775, 27.82, 29.89, 128.9, 131.5),
]


def test_r0_table(cantera_eq):
    t = np.array(TABLE_91)
    r0 = jnp.asarray(t[:, 0] * 1e-3)
    pr = P.make_params()
    a = plant.solve(pr, r0, P.R3_INITIAL, cantera_eq)
    b = plant.solve(pr, r0, P.R3_MAX, cantera_eq)
    np.testing.assert_allclose(a.phi_G, t[:, 1], rtol=0.015)
    np.testing.assert_allclose(a.p_4, t[:, 2] * 1e3, rtol=0.015)
    np.testing.assert_allclose(a.p_t4, t[:, 3] * 1e3, rtol=0.015)
    np.testing.assert_allclose(a.thrust, t[:, 4], rtol=0.015)
    np.testing.assert_allclose(b.thrust, t[:, 5], rtol=0.015)


FMIN_93 = [181.5, 163.0, 145.9, 130.0, 115.5, 102.2, 90.3, 79.5, 69.9, 61.4, 53.7, 46.9, 41.0, 35.8]
FMAX_93 = [292.7, 263.2, 236.2, 211.4, 188.6, 167.8, 148.7, 131.5, 116.0, 102.1, 89.5, 78.3, 68.5,
           60.0]


def test_altitude_range(cantera_eq):
    h = jnp.arange(23.0, 37.0) * 1e3
    lo, hi = plant.envelope(P.make_params(altitude=h), cantera_eq)
    np.testing.assert_allclose(lo, FMIN_93, rtol=0.015)
    np.testing.assert_allclose(hi, FMAX_93, rtol=0.015)


@pytest.mark.parametrize(
    "alpha_rel, eta_c, expected",
    [(1.0, 0.75, (79.5, 103.1, 128.9)), (0.8, 0.75, (67.4, 86.6, 107.2)),
     (1.2, 0.75, (88.1, 114.7, 144.2)), (1.0, 0.65, (68.3, 89.0, 111.7)),
     (1.0, 0.85, (90.3, 116.6, 145.5)), (0.8, 0.65, (57.1, 73.7, 91.7)),
     (1.2, 0.85, (99.4, 128.9, 161.7))],
)
def test_mc_sensitivities(cantera_eq, alpha_rel, eta_c, expected):
    """docs/physics.md §9.4 (30 km, r3 = 59.2 mm, F at r0 min / nom / max)."""
    pr = P.make_params(alpha=alpha_rel * P.ALPHA_NOMINAL, eta_c=eta_c)
    r0 = jnp.array([P.R0_MIN, P.R0_NOMINAL, P.R0_MAX])
    F = plant.solve(pr, r0, P.R3_INITIAL, cantera_eq).thrust
    np.testing.assert_allclose(F, expected, rtol=0.01)


def test_mc_feasible_fraction(cantera_eq):
    """§9.4: 100 N reachable in ~196/200 draws of the paper's spreads (the count depends on the
    random generator: the prototype's is unknown, so +-3 is allowed), at burn start and end."""
    rng = np.random.default_rng(0)
    alpha = rng.normal(P.ALPHA_NOMINAL, 0.1 * P.ALPHA_NOMINAL, 200)
    eta_c = rng.normal(0.75, 0.05, 200)
    lo, hi = plant.thrust_range(P.make_params(alpha=alpha, eta_c=eta_c), cantera_eq)
    feasible = np.all((np.asarray(lo) <= 100.0) & (np.asarray(hi) >= 100.0), axis=0)
    assert 193 <= feasible.sum() <= 199


def test_variants(cantera_eq):
    """§9.5: T_t0 override +4.9 %, KE nozzle +6.6 %; §6.2: the paper closure within 0.3 % at
    30 km and within 5 % at 23 km."""
    r0 = jnp.array([P.R0_MIN, P.R0_NOMINAL, P.R0_MAX])
    F = lambda pr, cfg=P.PlantConfig(): plant.solve(pr, r0, P.R3_INITIAL, cantera_eq, cfg).thrust  # noqa: E731
    np.testing.assert_allclose(F(P.make_params(T_t0_override=748.6)), (83.2, 108.1, 135.5),
                               rtol=0.01)
    np.testing.assert_allclose(F(P.make_params(), P.PlantConfig(nozzle_eff="KE")),
                               (84.9, 109.9, 137.3), rtol=0.01)
    base = F(P.make_params())
    paper = F(P.make_params(), P.PlantConfig(closure="paper"))
    np.testing.assert_allclose(paper, base, rtol=0.003)
    p23 = P.make_params(altitude=23e3)
    rel = np.asarray(F(p23, P.PlantConfig(closure="paper")) / F(p23) - 1)
    assert np.all(np.abs(rel) < 0.06) and np.mean(rel) > 0.0  # paper mode runs hotter at 23 km


def test_monotone_and_fixed_point(cantera_eq):
    """Thrust strictly increases with r0 at 23, 30, 36 km; the p_4 fixed point reaches a
    relative residual < 1e-8 everywhere in 23-36 km x cowl travel x burn (cold start)."""
    h = jnp.array([23e3, 26e3, 30e3, 33e3, 36e3])[:, None, None]
    r0 = jnp.linspace(P.R0_MIN, P.R0_MAX, 9)[None, :, None]
    r3 = jnp.linspace(P.R3_INITIAL, P.R3_MAX, 4)[None, None, :]
    o = plant.solve(P.make_params(altitude=h), r0, r3, cantera_eq)
    assert float(jnp.max(o.residual)) < 1e-8
    dF = np.diff(np.asarray(o.thrust), axis=1)
    assert np.all(dF > 0)
    assert np.all(np.isfinite(o.thrust))


def test_warm_start_fewer_iterations(cantera_eq):
    """Warm-started from a nearby point (du = 0.02), 5 passes reach the cold 12-pass answer to
    1e-8 (the contraction is ~0.1 per pass, docs/physics.md §6.1)."""
    pr = P.make_params()
    cold = plant.solve(pr, P.R0_NOMINAL, P.R3_INITIAL, cantera_eq)
    warm = plant.solve(pr, P.R0_NOMINAL + 2e-5, P.R3_INITIAL + 3e-6, cantera_eq,
                       guess=cold.guess, n_iter=5)
    ref = plant.solve(pr, P.R0_NOMINAL + 2e-5, P.R3_INITIAL + 3e-6, cantera_eq)
    assert float(warm.thrust) == pytest.approx(float(ref.thrust), rel=1e-8)


def test_jit_vmap_grad(cantera_eq, table):
    """The plant is jit/vmap-able (the vmapped call equals single calls) and differentiable:
    d thrust / d r_0 by ``jax.grad`` through the fixed point (tabulated equilibrium) equals a
    central finite difference.

    Tolerance 1e-8 relative: the central difference's truncation error, h^2 F^(3) / (6 F'), is
    ~1.3e-10 at h = 1 um (measured: 1.3e-8 at h = 10 um, falling as h^2); its round-off,
    ~eps F / (h F') ~ 1e-11, and the 12-pass fixed point's residual (< 1e-12 relative at its
    contraction of ~0.1 a pass) are smaller still. A gradient that misses a path (a
    stop_gradient, a non-differentiable lookup, a wrong chain rule) is off by percents."""
    f = jax.jit(lambda r0: plant.solve(P.make_params(), r0, P.R3_INITIAL, cantera_eq).thrust)
    r0 = jnp.array([0.050, 0.055])
    v = jax.vmap(f)(r0)
    np.testing.assert_allclose(v, [float(f(r0[0])), float(f(r0[1]))], rtol=1e-12)

    # The gradient runs in its own interpreter: XLA aborted (SIGABRT, no message) compiling
    # this vmap(grad) program twice inside the long-lived suite process (with the persistent
    # compilation cache on), never alone; a fresh process checks the same thing.
    p = subprocess.run([sys.executable, "-c", _GRAD], capture_output=True, text=True,
                       timeout=600, env=dict(os.environ, SFRJ_JAX_CACHE="off"))
    assert p.returncode == 0, p.stderr[-2000:]
    dF, fd = (np.asarray(x) for x in json.loads(p.stdout.strip().splitlines()[-1]))
    assert np.all(dF > 1e3)  # 2-9 N/mm here (docs/physics.md 9.1): a gradient, not 0
    np.testing.assert_allclose(dF, fd, rtol=1e-8)


_GRAD = """
import json
import jax, jax.numpy as jnp, numpy as np
import sfrj
from sfrj.physics import plant
from sfrj.physics import params as P
from surrogate import default_table

table = default_table()


def thrust(r0, r3, alt):
    return plant.solve(P.make_params(altitude=alt), r0, r3, table).thrust


# across the cowl travel, at both ends of the burn and of the altitude range
r0 = jnp.array([P.R0_MIN + 1e-4, P.R0_NOMINAL, 0.0561, P.R0_MAX - 1e-4])
r3 = jnp.array([P.R3_INITIAL, P.R3_MAX, P.R3_INITIAL, 0.064])
alt = jnp.array([30e3, 23e3, 36e3, 30e3])
dF = jax.jit(jax.vmap(jax.grad(thrust)))(r0, r3, alt)
F = jax.jit(jax.vmap(thrust))
h = 1e-6  # [m]
fd = (F(r0 + h, r3, alt) - F(r0 - h, r3, alt)) / (2 * h)
print(json.dumps([np.asarray(dF).tolist(), np.asarray(fd).tolist()]))
"""


def test_warm_started_newton_equals_newton_to_round_off(table):
    """Slow twin of the plant's Newton budget: each subsonic-Mach inversion takes
    ``n_newton = 2`` steps per fixed-point pass, warm-started from the previous pass; with 8
    per pass every inversion is converged to round-off. Both must give the same operating point
    (cold 12-pass solves over the envelope, tabulated equilibrium) to 1e-12, for both closures."""
    rng = np.random.default_rng(5)
    n = 300
    pr = P.make_params(rng.uniform(23e3, 36e3, n), 3.25, 4.44e-7 * rng.uniform(0.7, 1.3, n),
                       rng.uniform(0.6, 0.9, n))
    r0 = rng.uniform(P.R0_MIN, P.R0_MAX, n)
    r3 = rng.uniform(P.R3_INITIAL, P.R3_MAX, n)
    eq = table
    for closure in ("choked", "paper"):
        fast = plant.solve(pr, r0, r3, eq, P.PlantConfig(closure=closure))
        slow = plant.solve(pr, r0, r3, eq, P.PlantConfig(closure=closure, n_newton=8))
        assert P.PlantConfig().n_newton == 2
        for name in ("thrust", "p_4", "p_t4", "T_2", "M_2", "M_4", "dp_t_friction"):
            np.testing.assert_allclose(np.asarray(getattr(fast, name)),
                                       np.asarray(getattr(slow, name)), rtol=1e-12,
                                       err_msg=f"{closure}: {name}")


def test_static_gamma_powers_equal_generic_pow():
    """Air's exponents are integers (g(M): 3) or half-integers (p/p_t: 3.5): the static-gamma
    path multiplies; the traced-gamma path calls pow. Same numbers to round-off."""
    from sfrj.physics import gasdyn

    M = jnp.linspace(0.01, 0.99, 50)
    gam = jnp.asarray(1.4)  # an array: the generic path
    np.testing.assert_allclose(gasdyn.flow_function(M, 1.4), gasdyn.flow_function(M, gam),
                               rtol=1e-14)
    k = gasdyn.total_to_static_T(M, 1.4)
    np.testing.assert_allclose(gasdyn.static_to_total_p(k, 1.4), k ** (-1.4 / 0.4), rtol=1e-14)
    g = gasdyn.flow_function(M, 1.4)
    np.testing.assert_allclose(gasdyn.subsonic_mach(g, 1.4, 12), M, rtol=1e-12)
    np.testing.assert_allclose(gasdyn.subsonic_mach(g, gam, 12), M, rtol=1e-12)
    assert gasdyn.flow_exponent(1.4) == 3 and isinstance(gasdyn.flow_exponent(1.4), int)
