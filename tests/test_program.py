"""One compiled program for every effect campaign (docs/dynamics.md §10, campaigns.execution.engine.program):
the effects program, whose switches, delays, bounds mode and bounds model are per-case data,
against the slow twin, each spec's own static program (``engine.loop_config`` and
``engine.case_inputs``: the switches as compile-time options). Bitwise: the program takes the
exact expression of every switched-off effect (the tolerance is zero, and the docs say why the
sensors stay structural). Then the grid: a sweep of delays x PI gain scales x controllers
compiles one program per controller.

Sizes: 4 cases x 120 steps (one device; a fault at step 60): the checks are about equality of
the two programs, which holds at any size; four twin specs cover every lifted switch, and three
of them share one effects program (asserted), so the file compiles six loop programs.
"""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest

from campaigns import specs as S
from campaigns.execution import engine, grid
from campaigns.model import jaxcache
from campaigns.model.plant_inputs import equilibrium_model
from campaigns.sampling.cases import sample_cases
from campaigns.specs import engine_columns
from sfrj import loop
from sfrj.control import PRESETS

N, STEPS = 4, 120
MC1 = {"alpha": {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8},
       "eta_c": {"dist": "normal", "mean": 0.75, "std": 0.05}}
RAMP = {"commands": {"rule": "reachable-fraction", "fractions": [0.4]}}
#: each twin: (spec overrides, the centred pi's gain_scale). Together they lift every switch:
#: a frozen and a following climb, an actuator delay, the fuel lag, the three faults (the throat
#: fault without the actuator; the effectiveness and stuck faults need it and are refused
#: without it, docs/contracts.md §4.3), the three bounds models, the sensors with per-channel delays, and a
#: PI's gain_scale as data
TWINS = {
    "frozen-climb-delay-fuel-true": ({
        "effects": {"trajectory": "ramp", "bounds": "frozen", "actuator": True,
                    "actuator_delay_steps": 2, "fuel_lag": True, "bounds_model": "true"},
        "params": {"altitude_m": 23000.0, "altitude_end_m": 30000.0, "tau_a_s": 0.05,
                   "kappa_m2_s": 1e-7, "beta": 0.3}, **RAMP}, 0.5),
    "follow-climb-throat-no-actuator": ({
        "effects": {"trajectory": "ramp", "faults": ["throat"]},
        "params": {"altitude_m": 23000.0, "altitude_end_m": 30000.0, "fault_step": 60.0,
                   "fault_throat": -0.05}, **RAMP}, 1.0),
    "wrong-model-stuck": ({
        "effects": {"actuator": True, "bounds_model": "model",
                    "faults": ["effectiveness", "stuck"]},
        "params": {"model_alpha": 6.66e-7, "tau_a_s": 0.1, "fault_step": 60.0,
                   "fault_ke": 0.5},
        "commands": {"rule": "fixed", "values_N": [100.0]}}, 2.0),
    "sensors-delays": ({
        "effects": {"sensors": True, "sensor_delay_steps": [1, 0, 2]},
        "params": {"noise_thrust": 0.01, "tau_p_t4_s": 0.1},
        "commands": {"rule": "fixed", "values_N": [100.0]}}, 0.5),
}


def _spec(overrides: dict) -> dict:
    raw = {"name": "twin", "cases": N, "steps": STEPS, "histories": "none", "params": dict(MC1),
           "controller": "pi"}
    for k, v in overrides.items():
        raw[k] = {**raw.get(k, {}), **v} if k == "params" else v
    return S.resolve(raw)


def _rows(spec):
    rows = sample_cases(spec, np.arange(N))[list(engine_columns(spec))].reset_index(drop=True)
    rows["case_id"] = np.arange(N)
    return rows


@pytest.fixture(scope="module")
def eq():
    return equilibrium_model("table")


@pytest.fixture(scope="module")
def twins(eq):
    """Each twin's (spec, static run, program run, program config); the number of programs
    the effects program compiled for the four."""
    out = {}
    before = loop.simulate._cache_size()
    programs = set()
    for name, (overrides, gain_scale) in TWINS.items():
        spec = _spec(overrides)
        rows = _rows(spec)
        cmd = (engine.fraction_commands(spec, rows, eq)
               if spec["commands"]["rule"] == "reachable-fraction" else None)
        # a centred PI: its bounds follow a trajectory through following()'s shift, which the
        # frozen switch must undo exactly
        cfg = engine.loop_config(spec, "pi")
        cfg = cfg.with_controller(replace(PRESETS["pi"], centred_bounds=True,
                                          gain_scale=gain_scale))
        ci = engine.case_inputs(spec, rows, cmd)
        static = jax.tree_util.tree_map(np.asarray, loop.simulate(ci, cfg, eq))
        pcfg, pci = engine.lift(spec, rows, cfg, ci)
        programs.add(pcfg)
        lifted = jax.tree_util.tree_map(np.asarray, loop.simulate(pci, pcfg, eq))
        out[name] = (spec, static, lifted, pcfg)
    return out, programs, loop.simulate._cache_size() - before


@pytest.mark.parametrize("name", list(TWINS))
def test_effects_program_equals_static_program_bitwise(twins, name):
    spec, (h0, s0), (h1, s1), pcfg = twins[0][name]
    h1 = engine.semantic_history(h1, engine.effects_config(spec))
    compared = 0
    for field in h0._fields:
        a, b = getattr(h0, field), getattr(h1, field)
        assert (a is None) == (b is None), field
        if a is not None:
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), field
            compared += 1
    for field in s0._fields:
        assert np.array_equal(getattr(s0, field), getattr(s1, field)), f"summary.{field}"
    assert compared >= 17
    # the program is the effects program: every effect on, whatever the spec switched on
    fx = pcfg.effects
    assert fx.trajectory and fx.actuator and fx.fuel_lag and set(fx.faults) == {
        "effectiveness", "stuck", "throat"} and fx.bounds_model == "model"
    assert pcfg.controller.gain_scale == 1.0  # the spec's value is data
    # and something did happen: the twins are not trivially the quasi-static run
    assert np.isfinite(h0.thrust).all()


def test_twins_share_programs(twins):
    """The three twins without sensors ran in one program, the one with sensors in another."""
    _, programs, compiled = twins
    assert len(programs) == 2 and compiled == 2 + 4
    assert {p.effects.sensors for p in programs} == {False, True}


def test_the_switches_did_something(twins):
    """The twins are not trivially the quasi-static run: the climbs climb, the delayed
    actuator applies u two steps late, the stuck actuator freezes the applied cowl, the
    sensors' delays show in the measurement."""
    out = twins[0]
    _, (hf, _), _, _ = out["frozen-climb-delay-fuel-true"]
    assert hf.altitude[0, -1] > hf.altitude[0, 0] + 5000
    assert not np.array_equal(hf.r_0_cmd[:, :-2], hf.r_0[:, 2:])  # lagged as well as delayed
    _, (hs, _), _, _ = out["wrong-model-stuck"]
    assert np.ptp(hs.r_0[:, 61:], axis=1).max() == 0.0 and np.ptp(hs.r_0[:, :60], axis=1).min() > 0
    _, (hn, _), _, _ = out["sensors-delays"]
    np.testing.assert_array_equal(hn.y_meas[:, 1:, 1], hn.X_CO[:, 1:])  # X_CO: no delay
    assert not np.array_equal(hn.y_meas[:, 2:, 0], hn.p_t4[:, 2:])


def test_program_of_the_paper_campaigns_is_the_lean_one():
    """Without [effects] the program keeps the quasi-static loop (the paper's campaigns are
    unchanged); the PI's gain_scale is data there too."""
    spec = S.load("mc-alpha-eta", {"cases": N, "steps": 60})
    rows = _rows(spec)
    cfg, ci = engine.program(spec, "dmac", rows)
    assert cfg == engine.loop_config(spec, "dmac") and ci.effects is None and ci.options is None
    cfg, ci = engine.program(dict(spec, controller_options={"gain_scale": 0.3}), "pi-raw", rows)
    assert cfg.effects == loop.LoopConfig().effects and cfg.controller.gain_scale == 1.0
    np.testing.assert_array_equal(ci.options["gain_scale"], 0.3)


def test_options_that_are_not_batched_are_refused():
    spec = S.load("mc-alpha-eta", {"cases": N, "steps": 60})
    ci = engine.case_inputs(spec, _rows(spec))
    with pytest.raises(ValueError, match="not batched options of the dmac"):
        loop.simulate(replace(ci, options={"gain_scale": np.ones(N)}),
                      engine.loop_config(spec, "dmac"), equilibrium_model("table"))


def test_grid_of_delays_gain_scales_and_controllers_compiles_one_program_each(tmp_path,
                                                                                monkeypatch):
    """2 delays x 2 gain scales x 2 PI kinds x 4 draws: 8 cells, one compiled loop per
    controller (the issue's goal: 4 delays x 3 controllers compile 3, not 12), every batch
    of one shape (a cell's draws)."""
    from campaigns import api

    keys = {}
    compiled = jaxcache.compiled

    def recording(fn, args, static=(), **kw):
        if fn is loop.simulate:
            keys.setdefault(jaxcache._key(fn, args, static), args[1].controller.kind)
            assert args[0].command.shape[0] == 4  # one batch shape: a cell's draws
        return compiled(fn, args, static, **kw)

    monkeypatch.setattr(jaxcache, "compiled", recording)
    raw = {"name": "delays", "steps": 60, "histories": "none", "params": dict(MC1),
           "effects": {"actuator": True}, "commands": {"rule": "fixed", "values_N": [100.0]},
           "grid": {"draws": 4, "effects.actuator_delay_steps": [0, 2],
                    "controller_options.gain_scale": [1.0, 0.5],
                    "controller": ["pi", "pi-raw"]}}
    c = api.run(raw, out=tmp_path / "g", progress=False)
    assert c.complete and len(c.cases) == 2 * 2 * 2 * 4
    assert sorted(keys.values()) == ["pi", "pi-raw"]
    # the cells differ: the delay and the gain scale took effect
    u = c.cases.groupby(["effects_actuator_delay_steps", "controller_options_gain_scale",
                         "controller"])["settle_step"].apply(tuple)
    assert len(set(u)) > 1
    assert grid.batch_size(c.spec) == 4
