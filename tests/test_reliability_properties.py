"""Reliability: property-based tests (hypothesis) of the plant, the loop and bad input.

Valid inputs are drawn inside the paper's envelope: altitude 23-36 km, cowl travel r_0 47.88-59.28
mm, port radius r_3 59.2-68.6 mm, alpha and eta_c within +-3 sigma of the Monte Carlo laws
(4.44e-7 +- 10 %, 0.75 +- 0.05). Every example is a whole *batch* of points through one jitted,
vectorized call on the shipped table, so one compilation serves all examples and hypothesis can
afford many points. Invalid inputs go through the real CLI (``campaigns.cli.main``) and the real
API (``campaigns.run``): exit 2 / :class:`campaigns.core.errors.BadInput` (a ValueError) naming the
field, and nothing written.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import campaigns
from campaigns import specs as S
from campaigns.cli import main
from campaigns.core.errors import BadInput
from sfrj import loop
from sfrj.physics import params as P
from sfrj.physics import plant

ALT = (23e3, 36e3)
ALPHA = (P.ALPHA_NOMINAL * 0.7, P.ALPHA_NOMINAL * 1.3)  # +-3 sigma, sigma = 10 %
ETA_C = (0.75 - 0.15, 0.75 + 0.15)  # +-3 sigma, sigma = 0.05
R0 = (P.R0_MIN, P.R0_MAX)
R3 = (P.R3_INITIAL, P.R3_MAX)
#: smallest r_0 gap of a monotonicity pair [m]: dF ~ 4 N/mm, so 1e-5 mm gives ~4e-5 N, far above
#: the fixed point's error (residual < 1e-10 -> ~1e-8 N)
GAP_MIN = 1e-8
N_POINTS = 32  # = the 2^5 envelope corners: one compilation serves both tests

FAST = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@jax.jit
def _solve_pairs(table, alt, alpha, eta_c, r0, r3):
    """Plant at (N,) parameter points, each at the two cowl radii r0[:, 0] < r0[:, 1]."""
    pr = P.make_params(altitude=alt[:, None], alpha=alpha[:, None], eta_c=eta_c[:, None])
    return plant.solve(pr, r0, r3[:, None], table)


def _unit(n):
    return hnp.arrays(np.float64, (n,), elements=st.floats(0.0, 1.0))


def _scale(u, lo_hi):
    lo, hi = lo_hi
    return lo + (hi - lo) * u


@st.composite
def envelope_points(draw, n=N_POINTS):
    """(altitude [m], alpha, eta_c, r_0 pair [m] (n, 2) increasing, r_3 [m]) inside the
    envelope; the ends of every range are drawn too (hypothesis favours 0 and 1)."""
    alt, alpha, eta_c, r3, a, g = (draw(_unit(n)) for _ in range(6))
    r0_lo = _scale(a, (R0[0], R0[1] - GAP_MIN))
    r0_hi = r0_lo + GAP_MIN + g * (R0[1] - GAP_MIN - r0_lo)
    return (_scale(alt, ALT), _scale(alpha, ALPHA), _scale(eta_c, ETA_C),
            np.stack([r0_lo, r0_hi], axis=1), _scale(r3, R3))


@FAST
@given(pts=envelope_points())
def test_plant_finite_monotone_converged(table, pts):
    """Inside the envelope every output is finite and positive where physical, nothing leaves the
    table (no clamp), thrust strictly increases with r_0, and the cold-started p_4 fixed point
    reaches a relative residual < 1e-8."""
    alt, alpha, eta_c, r0, r3 = pts
    o = _solve_pairs(table, alt, alpha, eta_c, r0, r3)
    for name, x in zip(o._fields, o, strict=True):
        if name in ("guess", "clamped") or x is None:  # None: an output of a model option only
            continue
        assert np.all(np.isfinite(np.asarray(x))), name
    for x in o.guess:
        assert np.all(np.isfinite(np.asarray(x)))
    for name in ("thrust", "mdot_air", "mdot_f", "phi_G", "p_4", "p_t4", "T_t4", "u_e", "rdot"):
        assert np.all(np.asarray(getattr(o, name)) > 0), name
    assert not np.any(np.asarray(o.clamped))
    assert float(jnp.max(o.residual)) < 1e-8
    thrust = np.asarray(o.thrust)
    assert np.all(thrust[:, 1] > thrust[:, 0]), (
        np.min(thrust[:, 1] - thrust[:, 0]), r0[np.argmin(thrust[:, 1] - thrust[:, 0])])


def test_plant_envelope_corners(table):
    """Every corner of the envelope (2^5 points), as the property test's ends of ranges."""
    import itertools

    c = np.array(list(itertools.product(ALT, ALPHA, ETA_C, R3, R0)))
    assert len(c) == N_POINTS
    r0 = np.stack([c[:, 4], c[:, 4] + np.where(c[:, 4] == R0[1], -1e-4, 1e-4)], axis=1)
    r0.sort(axis=1)
    o = _solve_pairs(table, c[:, 0], c[:, 1], c[:, 2], r0, c[:, 3])
    assert np.all(np.isfinite(np.asarray(o.thrust))) and not np.any(np.asarray(o.clamped))
    assert float(jnp.max(o.residual)) < 1e-8
    assert np.all(np.diff(np.asarray(o.thrust), axis=1) > 0)


# --- the closed loop --------------------------------------------------------------------------
#: the batch shape of tests/test_loop.py's dmac case: in one pytest session they share the
#: compiled loop
LOOP_CASES, LOOP_STEPS = 3, 40


@st.composite
def loop_batches(draw):
    u = [draw(_unit(LOOP_CASES)) for _ in range(4)]
    return dict(altitude=_scale(u[0], ALT), alpha=_scale(u[1], ALPHA), eta_c=_scale(u[2], ETA_C),
                # commands anywhere from 40 to 160 N: infeasible ones (saturation) included
                command=_scale(u[3], (40.0, 160.0))[:, None] * np.ones(LOOP_STEPS),
                case_id=np.array(draw(st.lists(st.integers(0, 10**6), min_size=LOOP_CASES,
                                               max_size=LOOP_CASES, unique=True))))


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(batch=loop_batches())
def test_loop_finite_bounded_converged(table, batch):
    """The closed loop (default controller) on random envelope cases: thrust, u, K finite, u in
    the cowl travel, the port only grows, and the warm-started fixed point converges.

    The loop runs ``warm_iters = 5`` passes per step (sfrj/loop.py): while the cowl moves by
    ~1-2 mm a step (the first steps of a transient) that leaves a relative p_4 residual up to
    ~1e-5 (contraction ~0.1 per pass from a ~5 % jump), ~1e-3 N of thrust, 1000x inside the 1 %
    band; a move of du [mm] leaves ~1e-4 du. Once the cowl is still (|du| < 1e-3 mm over two
    steps) it is < 1e-8, as for the plant.
    """
    cfg = loop.LoopConfig(n_steps=LOOP_STEPS).with_controller("dmac")
    hist, summ = loop.simulate(loop.make_cases(**batch), cfg, table)
    h = jax.tree_util.tree_map(np.asarray, hist)
    assert np.all(np.isfinite(h.thrust)) and np.all(np.isfinite(h.u))
    assert np.all(np.isfinite(h.K)) and np.all(np.isfinite(h.Theta))
    assert np.all((h.u >= P.U_MIN - 1e-12) & (h.u <= P.U_MAX + 1e-12))
    assert np.all(np.diff(h.r_3, axis=1) >= 0) and np.all(h.r_3 <= P.R3_MAX)
    assert not np.any(h.clamped)
    res = h.residual
    assert float(np.asarray(summ.max_residual).max()) < 1e-4
    du = np.abs(np.diff(h.u, axis=1, prepend=h.u[:, :1]))   # the cowl move into step k+1
    # r_0 at step k is set by u[k-1]: still when u[k-2] -> u[k-1] and u[k-3] -> u[k-2] are small
    still = np.zeros_like(res, bool)
    still[:, 3:] = (du[:, 1:-2] < 1e-3) & (du[:, 2:-1] < 1e-3)
    assert np.all(res[still] < 1e-8), res[still].max()


# --- bad input: CLI ---------------------------------------------------------------------------
#: CLI flag -> (lo, hi) of `sfrj plant` (campaigns.model.plant_inputs)
PLANT_FLAGS = {"--altitude-km": (20.0, 40.0), "--mach": (2.5, 3.8), "--r0-mm": (47.88, 59.28),
               "--r3-mm": (59.2, 68.6), "--alpha": (0.0, 4.44e-6), "--eta-c": (0.0, 1.0)}


@st.composite
def bad_plant_option(draw):
    flag = draw(st.sampled_from(sorted(PLANT_FLAGS)))
    lo, hi = PLANT_FLAGS[flag]
    open_lo = flag in ("--alpha", "--eta-c")
    bad_number = st.one_of(
        st.floats(max_value=lo, exclude_max=not open_lo, allow_nan=False, allow_infinity=True),
        st.floats(min_value=hi, exclude_min=True, allow_nan=False, allow_infinity=True),
        st.just(math.nan),
    ).map(repr)
    junk = st.text(st.characters(codec="ascii", categories=("L", "P", "S")), min_size=1,
                   max_size=8).filter(lambda s: _not_a_number(s))
    return flag, draw(st.one_of(bad_number, junk))


def _not_a_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return True
    return False


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # capsys: read each time
@given(bad=bad_plant_option())
def test_cli_plant_bad_value_exits_2_naming_the_flag(bad, capsys):
    flag, value = bad
    rc = main(["plant", f"{flag}={value}", "--json"])
    out, err = capsys.readouterr()
    assert rc == 2, (flag, value, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "allowed" in lines[0], lines
    assert "Traceback" not in err and out == ""


# --- bad input: API ---------------------------------------------------------------------------
#: (override, the field BadInput must name); each is invalid on the `step` campaign
BAD_OVERRIDES = [
    ({"steps": 0}, "steps"), ({"steps": 2.5}, "steps"), ({"steps": "60"}, "steps"),
    ({"cases": -1}, "cases"), ({"cases": True}, "cases"), ({"seed": -3}, "seed"),
    ({"chunk": 0}, "chunk"), ({"dt_s": 0.0}, "dt_s"), ({"dt_s": math.inf}, "dt_s"),
    ({"dt_s": math.nan}, "dt_s"), ({"mach": 5.0}, "mach"), ({"mach": None}, "mach"),
    ({"controller": "lqr"}, "controller"), ({"equilibrium": "ideal"}, "equilibrium"),
    ({"histories": "some"}, "histories"), ({"bogus": 1}, "bogus"),
    ({"params": {"alpha": -4e-7}}, "params.alpha"), ({"params": {"alpha": math.nan}}, "params.alpha"),
    ({"params": {"eta_c": 1.5}}, "params.eta_c"), ({"params": {"eta_c": "high"}}, "params.eta_c"),
    ({"params": {"altitude_m": 80e3}}, "params.altitude_m"),
    ({"params": {"altitude_m": {"dist": "uniform", "lo": 23e3, "hi": 45e3}}},
     "params.altitude_m.hi"),
    ({"params": {"eta_c": {"dist": "normal", "mean": 0.75, "std": -0.1}}}, "params.eta_c.std"),
    ({"params": {"lam": 1.5}}, "params.lam"), ({"params": {"R_2": 0.0}}, "params.R_2"),
    ({"convergence": {"tol": -0.01}}, "convergence.tol"),
    ({"convergence": {"window": 0}}, "convergence.window"),
    ({"commands": {"values_N": [100.0, -5.0]}}, "commands.values_N[1]"),
    ({"commands": {"values_N": []}}, "commands.values_N"),
    ({"sweep": {"alpha": [1e-7]}}, "sweep.alpha"),
]


@pytest.mark.parametrize("override, field", BAD_OVERRIDES,
                         ids=[f for _, f in BAD_OVERRIDES])
def test_api_bad_override_raises_badinput_naming_the_field(tmp_path, override, field):
    out = tmp_path / "out"
    with pytest.raises(ValueError) as exc:
        campaigns.run("step", out=out, progress=False, **override)
    assert isinstance(exc.value, BadInput)
    assert exc.value.field == field and field in str(exc.value) and "allowed" in str(exc.value)
    assert not out.exists()


#: values of every kind a notebook might pass by mistake
ANY_VALUE = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=3),
    max_leaves=6)
FIELDS = ["steps", "cases", "seed", "chunk", "dt_s", "mach", "controller", "equilibrium",
          "histories", "stop_at_burnout", "name", "params.alpha", "params.eta_c",
          "params.altitude_m", "params.lam", "params.alpha.std", "convergence.tol",
          "convergence.window", "commands.values_N", "commands.segment_steps", "commands.rule",
          "sweep", "sweep.lam", "format"]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(field=st.sampled_from(FIELDS), value=ANY_VALUE)
def test_spec_validation_fails_only_with_badinput(field, value):
    """Any value for any field: the spec resolves, or BadInput names a field under the one
    overridden. Never another exception (a TypeError or KeyError would be a bug)."""
    try:
        spec = S.load("step", {field: value})
    except BadInput as exc:
        top = field.split(".")[0]
        assert exc.field.startswith(top) or exc.field in ("convergence.window", "cases"), (
            field, value, exc.field)
        return
    S.spec_hash(spec)       # a resolved spec is JSON-serializable and hashable
