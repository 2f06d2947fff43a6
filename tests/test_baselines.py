"""The PI baselines without envelope normalization (sfrj.control.baselines, docs/controller.md
§12): against their slow twin, the schedule against finite differences of the plant, the tuning
against the presets' numbers, convergence at the tuning point, and the spec path.

Tolerances (each with its reason at the assertion):

- batched loop vs :func:`sfrj.reference.simulate_reference`: no solver in the loop, only the PI
  arithmetic and the same plant (a jitted single-case solve vs the vmapped batch: XLA rounds
  them differently at ~1e-13 relative); over 80 steps of a stable loop that stays below ~1e-11,
  so thrust rtol 1e-9 and u atol 1e-9 leave two decades;
- the grid's slopes vs central finite differences of ``plant.solve`` in r_0 with a 0.01 mm step:
  truncation (h^2 F'''/6) measured at ~1.3e-8 relative, round-off eps F / h ~ 1e-12, so 1e-6;
  the interpolated slope between nodes: 0.6 % (log-bilinear interpolation error on this grid,
  measured at most 0.40 % over 400 random points of 20-40 km x Mach 2.5-3.8, 0.09 % inside
  23-36 km x Mach 2.6-3.8);
- the tuning vs the presets' numbers (written by ``benchmarks/tune_pi.py`` with ``repr``): the
  same code on the same table, so 1e-10 relative (only XLA's fusion on another machine moves
  them, at ~1e-13).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from conftest import main_rc

import campaigns
from campaigns import specs as specmod
from campaigns.core.errors import BadInput, Inert
from campaigns.execution import engine
from campaigns.results import analysis
from sfrj import loop
from sfrj.control import PRESETS, REGISTRY, _pi_tuned, baselines, tuning
from sfrj.physics import plant
from sfrj.physics.params import R0_NOMINAL, R3_INITIAL, U_SCALE, PlantConfig, make_params
from sfrj.reference import reference_slope, simulate_reference

STEPS = 80
KINDS = ("pi-raw", "pi-normalized", "pi-scheduled")


@pytest.fixture(scope="module")
def cases(table):
    """4 cases off the schedule's nodes, commands at fractions of each case's envelope; the last
    one first asks for more than the cowl can give (saturation, anti-windup), then comes back."""
    rng = np.random.default_rng(2)
    alt = np.array([24.4e3, 27.3e3, 31.65e3, 34.2e3])
    mach = np.array([2.93, 3.25, 3.57, 3.08])
    env = jax.vmap(lambda p: loop.envelope_bounds(p, table, PlantConfig()))(
        make_params(alt, mach))
    lo, hi = np.asarray(env.lo)[:, 2], np.asarray(env.hi)[:, 2]
    frac = np.array([[0.4, 0.6], [0.3, 0.7], [0.6, 0.4], [1.2, 0.5]])
    f = np.repeat(frac, STEPS // 2, axis=1)
    cmd = lo[:, None] + f * (hi - lo)[:, None]
    return loop.make_cases(command=cmd, altitude=alt, mach=mach,
                           alpha=rng.normal(4.44e-7, 4.44e-8, 4), eta_c=rng.normal(0.75, 0.05, 4))


@pytest.mark.parametrize("preset,scale", [("pi-raw", 1.0), ("pi-normalized", 1.0),
                                          ("pi-scheduled", 1.0), ("pi-raw", 0.5),
                                          ("pi-scheduled", 0.3), ("pi", 0.5)])
def test_batched_loop_equals_the_reference_loop(table, cases, preset, scale):
    """The batch takes ``gain_scale`` as per-case data (``ControllerConfig.batched``, as the
    campaigns' PI family does), so the six cases compile four programs, one per kind; the slow
    twin takes it as the config's number."""
    from dataclasses import replace

    fast, _ = loop.simulate(loop.replace(cases, options={"gain_scale": np.full(4, scale)}),
                            loop.LoopConfig(n_steps=STEPS).with_controller(preset), table)
    cfg = loop.LoopConfig(n_steps=STEPS).with_controller(
        replace(PRESETS[preset], gain_scale=scale))
    ref = simulate_reference(cases, cfg, table)
    u = np.asarray(fast.u)
    assert np.ptp(u, axis=1).min() > 0.1  # every case moves the cowl
    assert (np.abs(u[3]) >= 5.69).any()  # the last case saturates
    # thrust 1e-9, u and K 1e-9: see the module docstring (PI arithmetic only, no solver)
    np.testing.assert_allclose(np.asarray(fast.thrust), ref.thrust, rtol=1e-9)
    np.testing.assert_allclose(u, ref.u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(fast.K), ref.K, rtol=1e-9, atol=1e-12)
    assert not np.asarray(fast.gain_accepted).any()


def _fd_slope(table, h, m, step=1e-5):
    """dF/du [N/mm] by central differences of plant.solve in r_0 (step [m])."""
    pr = make_params(np.asarray(h, float), np.asarray(m, float))
    F = [np.asarray(plant.solve(pr, R0_NOMINAL + d, R3_INITIAL, table).thrust)
         for d in (step, -step)]
    return -U_SCALE * (F[0] - F[1]) / (2 * step)


def test_scheduled_slope_against_finite_differences(table):
    cfg = PRESETS["pi-scheduled"]
    H, M = np.asarray(cfg.altitudes_m), np.asarray(cfg.machs)
    S = np.asarray(cfg.slopes)
    # the nodes (a spread subset): jacfwd vs central differences, 1e-6 (truncation ~1e-8)
    ii, jj = np.meshgrid(np.arange(0, H.size, 4), np.arange(0, M.size, 3), indexing="ij")
    fd = _fd_slope(table, H[ii], M[jj])
    np.testing.assert_allclose(S[ii, jj], fd, rtol=1e-6)
    # the interpolated schedule (the controller's and the slow twin's) between the nodes
    rng = np.random.default_rng(3)
    h, m = rng.uniform(23e3, 36e3, 12), rng.uniform(2.6, 3.8, 12)
    fd = _fd_slope(table, h, m)
    s = np.asarray(baselines.scheduled_slope(h, m, cfg))
    np.testing.assert_allclose(s, fd, rtol=6e-3)  # log-bilinear interpolation error
    # the two interpolations agree to round-off; the schedule is exact at a node
    twin = [reference_slope(a, b, cfg) for a, b in zip(h, m, strict=True)]
    np.testing.assert_allclose(s, twin, rtol=1e-13)
    i, j = list(H).index(30e3), list(M).index(3.3)
    assert float(baselines.scheduled_slope(30e3, 3.3, cfg)) == pytest.approx(S[i, j], rel=1e-14)
    # outside the grid the edge holds
    assert float(baselines.scheduled_slope(45e3, 4.5, cfg)) == pytest.approx(S[-1, -1],
                                                                              rel=1e-14)


def test_scheduled_gain_in_the_loop_is_the_plants_slope(table, cases):
    """The K_q the loop applies is li / (dF/du) at the case's altitude and Mach (FD)."""
    cfg = loop.LoopConfig(n_steps=4).with_controller("pi-scheduled")
    cut = loop.make_cases(command=np.asarray(cases.command)[:, :4],
                          altitude=np.asarray(cases.params.altitude),
                          mach=np.asarray(cases.params.mach))
    h, _ = loop.simulate(cut, cfg, table)
    fd = _fd_slope(table, cut.params.altitude, cut.params.mach)
    np.testing.assert_allclose(np.asarray(h.K)[:, 0, 3], _pi_tuned.LI / fd, rtol=6e-3)


def test_the_tuning_reproduces_the_presets(table):
    t = tuning.tune(table)
    for key in ("s0", "F0", "W0", "g_pi", "LP", "LI", "KP_RAW", "KI_RAW", "KP_REL", "KI_REL"):
        assert t[key] == pytest.approx(getattr(_pi_tuned, key), rel=1e-10), key
    assert t["ALTITUDES_M"] == _pi_tuned.ALTITUDES_M and t["MACHS"] == _pi_tuned.MACHS
    np.testing.assert_allclose(t["SLOPES"], _pi_tuned.SLOPES, rtol=1e-10)
    # the presets use exactly those numbers
    raw, rel, sch = (PRESETS[k] for k in KINDS)
    assert (raw.kp, raw.ki) == (_pi_tuned.KP_RAW, _pi_tuned.KI_RAW)
    assert (rel.kp, rel.ki) == (_pi_tuned.KP_REL, _pi_tuned.KI_REL)
    assert (sch.lp, sch.li, sch.slopes) == (_pi_tuned.LP, _pi_tuned.LI, _pi_tuned.SLOPES)
    assert all(PRESETS[k].anti_windup and PRESETS[k].gain_scale == 1.0 for k in KINDS)
    assert {PRESETS[k].kind for k in KINDS} <= set(REGISTRY)
    # pi's nominal poles: g kp and g ki of every baseline at 30 km are pi's
    assert t["KP_RAW"] * t["s0"] == pytest.approx(-1.5 * t["g_pi"], rel=1e-14)
    assert t["KI_REL"] * t["s0"] / t["F0"] == pytest.approx(-2.0 * t["g_pi"], rel=1e-14)
    assert np.sort(tuning.poles(t["LP"], t["LI"])) == pytest.approx([-0.334, 0.750], abs=1e-3)


@pytest.fixture(scope="module")
def nominal(table):
    """Every PI preset on 4 cases at 30 km, Mach 3.25 (nominal and perturbed alpha, eta_c), a
    95 -> 105 N step, 80 steps: the shape and per-case ``gain_scale`` (1) of
    test_batched_loop_equals_the_reference_loop, so these runs reuse its programs. Each
    segment is 40 steps, twice the 20-step window the convergence check needs after settling
    (the presets settle in <= 20 steps, asserted below)."""
    cmd = np.repeat([[95.0] * 40 + [105.0] * 40], 4, axis=0)
    cs = loop.make_cases(command=cmd, alpha=[4.44e-7, 4.0e-7, 4.9e-7, 4.44e-7],
                         eta_c=[0.75, 0.72, 0.78, 0.70], options={"gain_scale": 1.0})
    cfg = loop.LoopConfig(n_steps=STEPS)
    return {p: loop.simulate(cs, cfg.with_controller(p), table)[0]
            for p in ("pi", *KINDS)}


def test_each_preset_converges_on_a_nominal_step(nominal):
    for p, h in nominal.items():
        th, cmd = np.asarray(h.thrust), np.asarray(h.command)
        for i in range(th.shape[0]):
            a = analysis.analyze_case(th[i], cmd[i], [40, 40], tol=0.01, window=20)
            assert a["converged"], (p, i)
            assert 0 < a["segment_settle_steps"][1] <= 20, (p, i, a)


def test_at_the_tuning_point_raw_and_scheduled_are_pi(nominal):
    """At 30 km and Mach 3.25 the raw gains are pi's gains over the envelope's half width and
    the schedule gives them back: the same closed loop as pi, to round-off (rtol 1e-9: the error
    is computed in N instead of on the normalized scale, ~1e-14 N per step)."""
    for p in ("pi-raw", "pi-scheduled"):
        np.testing.assert_allclose(np.asarray(nominal[p].thrust), np.asarray(nominal["pi"].thrust),
                                   rtol=1e-9, err_msg=p)
        np.testing.assert_allclose(np.asarray(nominal[p].u), np.asarray(nominal["pi"].u),
                                   rtol=1e-8, atol=1e-9, err_msg=p)


# ----------------------------------------------------------------------------- the spec path

SPEC = {"name": "pi-raw-test", "cases": 4, "steps": 60, "histories": "none", "controller": "pi-raw",
        "convergence": {"window": 20},
        "params": {"alpha": {"dist": "truncnorm", "mean": 4.44e-7, "std": 4.44e-8,
                             "lo": 3e-7, "hi": 6e-7}},
        "controller_options": {"gain_scale": 0.5}}


def test_a_spec_runs_pi_raw_with_a_gain_scale(tmp_path):
    c = campaigns.run(dict(SPEC), out=tmp_path / "c", progress=False)
    assert c.complete and len(c.cases) == 4
    assert c.cases["converged"].all()
    cfg = engine.loop_config(c.spec, "pi-raw").controller
    assert cfg == PRESETS["pi-raw"].__class__(anti_windup=True, gain_scale=0.5)


def test_controller_options_apply_to_the_kinds_that_have_them():
    """Each option reaches the kinds whose config has it; an option the spec's controller lacks
    is refused (docs/contracts.md §4.3); noise_variance reaches every kind (all add the
    excitation; before, the PI kinds ignored it)."""
    spec = specmod.resolve({**SPEC, "controller_options": {"gain_scale": 0.25,
                                                          "noise_variance": True}})
    for p in ("pi", *KINDS):
        c = engine.loop_config(spec, p).controller
        assert c.gain_scale == 0.25 and c.noise_variance is True, p
    with pytest.raises(Inert) as exc:  # pi-raw has no gain
        specmod.resolve({**SPEC, "controller_options": {"gain_scale": 0.25, "gain": "sda"}})
    assert exc.value.field == "controller_options.gain"
    d = engine.loop_config(specmod.resolve(
        {**SPEC, "controller": "dmac", "controller_options": {"noise_variance": True,
                                                              "gain": "sda"}}), "dmac").controller
    assert d.noise_variance is True and d.gain == "sda" and not hasattr(d, "gain_scale")
    # no options: the presets as they are
    bare = specmod.resolve({k: v for k, v in SPEC.items() if k != "controller_options"})
    assert "controller_options" not in bare
    assert all(engine.loop_config(bare, p).controller == PRESETS[p] for p in PRESETS)


@pytest.mark.parametrize("value", [0, -0.5, "half", True])
def test_a_bad_gain_scale_is_refused(value):
    with pytest.raises(BadInput) as exc:
        specmod.resolve({**SPEC, "controller_options": {"gain_scale": value}})
    assert exc.value.field == "controller_options.gain_scale"


def test_a_bad_gain_scale_exits_2_with_one_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\ncases = 4\nsteps = 60\ncontroller = "pi-raw"\n'
                 "[controller_options]\ngain_scale = -1.0\n")
    rc = main_rc(["campaign", "run", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "controller_options.gain_scale" in err and "> 0" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_grid_traces_a_pi_family():
    """A grid axis over controller_options.gain_scale gives each cell its scaled preset."""
    base = {k: v for k, v in SPEC.items() if k not in ("controller_options", "cases")}
    spec = specmod.resolve({**base, "grid": {"draws": 2, "controller": ["pi", "pi-raw"],
                                                    "controller_options": {
                                                        "gain_scale": [1.0, 0.5, 0.25]}}})
    got = set()
    for cell in range(specmod.n_cells(spec)):
        cs = specmod.cell_spec(spec, cell)
        c = engine.loop_config(cs, cs["controller"]).controller
        got.add((c.kind, c.gain_scale))
    assert got == {(k, s) for k in ("pi", "pi-raw") for s in (1.0, 0.5, 0.25)}


def test_scheduled_gains_follow_a_trajectory(table):
    """On a climb the scheduled PI's K_q at step k is li / s(h_k, M_k) of the profile (the slow
    twin's SciPy interpolation: round-off, rtol 1e-12), and the fixed-gain kinds keep theirs."""
    from sfrj.physics.effects import EffectsConfig

    n = 40
    alt = np.linspace([24e3, 26e3, 28e3, 30e3], [34e3, 33e3, 25e3, 30e3], n).T
    mach = np.linspace([3.0, 3.3, 2.8, 2.6], [3.2, 3.7, 2.8, 3.8], n).T
    cs = loop.make_cases(command=np.full((4, n), 100.0), altitude_profile=alt, mach_profile=mach)
    cfg = loop.LoopConfig(n_steps=n, effects=EffectsConfig(trajectory=True))
    sch = PRESETS["pi-scheduled"]
    h, _ = loop.simulate(cs, cfg.with_controller(sch), table)
    K = np.asarray(h.K)[..., 3]
    want = np.array([[sch.li / reference_slope(a, b, sch) for a, b in zip(ra, rm, strict=True)]
                     for ra, rm in zip(alt, mach, strict=True)])
    np.testing.assert_allclose(K, want, rtol=1e-12)
    assert np.isfinite(np.asarray(h.thrust)).all()
    raw, _ = loop.simulate(cs, cfg.with_controller("pi-raw"), table)
    assert (np.asarray(raw.K)[..., 3] == _pi_tuned.KI_RAW).all()
