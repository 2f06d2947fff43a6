"""Every input takes effect or is refused (issue "Nothing inert", docs/contracts.md §4.3).

1. **Generated from the spec's declared tables** (``campaigns.specs``: ``PARAMS``,
   ``EFFECT_PARAMS``, the ``[effects]`` keys, ``CONTROLLER_OPTIONS``, ``SWEEPABLE``): each leaf
   set to a non-default value, in each context (every controller preset x effect switches), is
   either refused with exit-2 input error naming its field, or **changes the run**. No third
   outcome. The criterion is the run itself (issue 33, item 5: a leaf that changed what the
   engine receives, the loop config or the case inputs, and yet not the run, passed the old
   criterion: a fault at its identity magnitude, a ramp ending where it starts, a trajectory
   table's overridden altitude and Mach, noise_variance without excitation). Per controller, the
   contexts with effects (actuator, ramp, faults) share the effects program
   (``campaigns.execution.engine.program``: every effect magnitude, fault, bounds mode and batched
   option is per-case data), so their bases and every accepted leaf that keeps that program go
   into ONE batch of the engine (40 steps, the faults at step 20), whose histories (thrust and
   u) must differ bitwise from their context base's case: one compiled program per controller.
   The no-effects context is lifted into the same effects program (every effect off by its
   data, as ``engine.lift`` lifts any spec), so its leaves, the effect switches among them, are
   held to the run as well. A leaf that changes the static program even there (the sensors and
   their delays, the knots, a non-batched controller option such as ``gain`` or the lags) and
   the sensors' context, a program of its own, are held to the engine view: the loop config or
   case inputs must differ (a program of their own per leaf would cost ~10 s of compilation
   each, ~60 programs).
2. **The declarations against the loop** (the slow twin of 1, whose "changes what the engine
   receives" could still be ignored by a controller): in one batch of the effects program, a
   case with a controller parameter changed, the bounds not following, or the bounds' model
   nominal, runs bitwise like the base case exactly where ``ControllerConfig.case_params``,
   ``uses_bounds`` and ``follows_bounds()`` say the controller does not read it, and differs
   where they say it does. The effectiveness fault with the actuator on changes the run from the
   fault step on (the study row that measured nothing: issue 21, finding 1).
3. The findings of the issues, one by one, through the CLI (exit 2, one line, nothing written).
"""

from __future__ import annotations

import copy
import dataclasses
import json

import jax
import numpy as np
import pytest
from conftest import main_rc

from campaigns import specs as S
from campaigns.core.errors import BadInput, Inert
from campaigns.execution import engine
from campaigns.sampling.cases import sample_cases
from campaigns.studies import adaptation as study
from sfrj.control import PRESETS

BASE = {"name": "inert", "cases": 2, "steps": 40, "histories": "none",
        "convergence": {"window": 10},
        "params": {"alpha": {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8}},
        "commands": {"rule": "fixed", "values_N": [100.0]}}

#: the effect contexts every leaf is tried in (with each controller preset): effects switches
#: and the magnitudes they need (a ramp that ends elsewhere, faults at step 20 of 40, an actuator
#: with a lag and sensors with noise: the ideal ones are refused as inert)
CONTEXTS = {"no effects": None, "actuator": ({"actuator": True}, {"tau_a_s": 0.05}),
            "sensors": ({"sensors": True}, {"noise_thrust": 0.01}),
            "ramp + actuator": ({"trajectory": "ramp", "actuator": True},
                                {"altitude_end_m": 32000.0, "tau_a_s": 0.05}),
            "faults + actuator": ({"actuator": True, "faults": ["effectiveness", "throat"]},
                                  {"fault_step": 20.0, "fault_ke": 0.3, "fault_throat": -0.05,
                                   "tau_a_s": 0.05})}
#: leaf values other than the generic ones (inside a 40-step run, and where they bind)
_LEAF_VALUES = {"fault_step": 30.0, "rate_mm_s": 1.0}


def _non_default_options(controller: str) -> dict:
    """controller_options -> a value other than the preset's own (every declared option)."""
    ccfg = PRESETS[controller]
    out = {}
    for key, (t, allowed) in S.CONTROLLER_OPTIONS.items():
        have = getattr(ccfg, key, None)
        if t is bool:
            out[key] = not bool(have)
        elif allowed is not None:
            out[key] = next(v for v in allowed if v != have)
        elif key == "gain_scale":
            out[key] = 0.5
        else:  # the lags
            out[key] = 2 if have != 2 else 3
    return out


def _leaves(controller: str) -> list[tuple[str, object]]:
    """(dotted key, non-default value) of every declared spec leaf."""
    leaves = []
    for name, (default, *_range) in S.PARAMS.items():
        if name in S.CONTROLLER_PARAMS:
            leaves.append((f"params.{name}", default * 2.0 if name != "lam" else 0.99))
    for name, row in S.EFFECT_PARAMS.items():
        default, lo = row[0], row[1]
        # inside the range, away from the default: halfway to the lower end, or 0.1 from 0
        value = _LEAF_VALUES.get(name, 0.5 * (lo + default) if default else 0.1)
        leaves.append((f"params.{name}", value))
    leaves += [("effects.trajectory", "ramp"), ("effects.bounds", "frozen"), ("effects.knots", 5),
               ("effects.actuator", True), ("effects.actuator_delay_steps", 2),
               ("effects.fuel_lag", True), ("effects.sensors", True),
               ("effects.sensor_delay_steps", [0, 0, 2]), ("effects.faults", ["effectiveness"]),
               ("effects.faults", ["stuck"]), ("effects.faults", ["throat"]),
               ("effects.bounds_model", "true"), ("effects.bounds_model", "model")]
    leaves += [(f"controller_options.{k}", v) for k, v in _non_default_options(controller).items()]
    leaves += [(f"sweep.{name}", [S.PARAMS[name][0], S.PARAMS[name][0] * 0.5])
               for name in S.SWEEPABLE]
    return leaves


def _raw(controller: str, effects) -> dict:
    raw = copy.deepcopy(BASE)
    raw["controller"] = controller
    effects, params = effects if isinstance(effects, tuple) else (effects, {})
    if effects is not None:
        raw["effects"] = dict(effects)
    raw["params"].update(params)
    return raw


def _with(raw: dict, key: str, value) -> dict:
    raw = copy.deepcopy(raw)
    if key.startswith("sweep."):
        raw["sweep"] = {key[len("sweep."):]: value}
        raw["cases"] = len(value)
        return raw
    if key.startswith("effects.") and "effects" not in raw:
        raw["effects"] = {}
    if key == "effects.faults":  # with the magnitudes a fault needs (bare: refused, see below)
        for name, x in (("fault_step", 20.0), ("fault_ke", 0.3), ("fault_throat", -0.05)):
            need = S.EFFECT_PARAMS[name][5]
            if need == "faults" or need in value:
                raw["params"].setdefault(name, x)
        # the context's magnitudes of a fault the leaf drops go with it (as a grid's cells)
        return S.model._drop_inactive_effect_params(S.apply_overrides(raw, {key: value}))
    return S.apply_overrides(raw, {key: value})


def _engine_view(spec: dict):
    """What the engine receives: the static loop configuration and the case inputs."""
    cases = sample_cases(spec, np.arange(min(spec["cases"], 2)))
    cfg = engine.loop_config(spec, spec["controller"])
    ci = engine.case_inputs(spec, cases)
    leaves, tree = jax.tree_util.tree_flatten(ci)
    return cfg, tree, [np.asarray(x) for x in leaves]


def _same(a, b) -> bool:
    (cfg_a, tree_a, la), (cfg_b, tree_b, lb) = a, b
    return (cfg_a == cfg_b and tree_a == tree_b
            and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(la, lb, strict=True)))


def _effects_program(spec, controller, rows):
    """``(cfg, inputs)`` of ``spec``'s cases in the effects program
    (campaigns.execution.engine.program_effects): a spec with effects is there already; a lean
    one (no effects) is lifted there the way ``engine.lift`` lifts any other, every effect off
    by its data (``program_effect_params``: the actuator's switch, beta = 1, the faults at
    infinity, the nominal bounds' model) and its constant flight as a constant profile. So the
    no-effects context's leaves run in the same program as the other contexts' and are held to
    the run too."""
    from sfrj.physics.effects import EffectsConfig

    cfg, ci = engine.program(spec, controller, rows)
    if cfg.effects != EffectsConfig():
        return cfg, ci
    shape = ci.command.shape
    ci = dataclasses.replace(
        ci, altitude_profile=jax.numpy.broadcast_to(ci.params.altitude[:, None], shape),
        mach_profile=jax.numpy.broadcast_to(ci.params.mach[:, None], shape),
        effects=engine.program_effect_params(spec, rows))
    return dataclasses.replace(cfg, effects=engine.program_effects(EffectsConfig(actuator=True))), ci


def _batch(specs_rows, controller):
    """One engine call: the rows of several specs of one effects program, concatenated."""
    progs = [_effects_program(sp, controller, rows) for sp, rows in specs_rows]
    cfg = progs[0][0]
    assert all(c == cfg for c, _ in progs)
    ci = jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(x) for x in a]),
                                *[c for _, c in progs])
    return cfg, ci


@pytest.mark.parametrize("controller", list(PRESETS))
def test_every_leaf_takes_effect_or_is_refused(controller, table):
    """Each declared leaf x each effect context of this controller: refused naming the leaf,
    or the run changes (module docstring: one batch per controller for the effects program's
    leaves, the engine view for the others). Counted, so that a table that stops being read
    fails too."""
    from sfrj import loop

    refused = viewed = 0
    batch = []  # (where, spec, rows, index of the leaf's compared row, index of its base's)
    for context, effects in CONTEXTS.items():
        raw = _raw(controller, effects)
        base_spec = S.resolve(copy.deepcopy(raw))
        base_rows = sample_cases(base_spec, np.arange(2))
        base_cfg = _effects_program(base_spec, controller, base_rows)[0]
        base = _engine_view(base_spec)
        # the effects program without sensors (the sensors' is a program of its own); the
        # no-effects context lifted into it (_effects_program)
        effects_program = not base_cfg.effects.sensors
        if effects_program:
            batch.append((context, base_spec, base_rows, None, None))
        base_at = len(batch) - 1
        for key, value in _leaves(controller):
            probe = _with(raw, key, value)
            if probe == raw:  # the context's own value: not a change
                continue
            where = f"{key} = {value!r} with controller {controller!r}, {context}"
            try:
                spec = S.resolve(probe)
            except BadInput as exc:
                head = key.split(".")[1] if key.startswith(("params.", "sweep.")) else key
                assert head in exc.field or key in exc.field, (where, str(exc))
                refused += 1
                continue
            # a sweep is per case: its point 1 (half the default) against the base's case 1
            row = 1 if key.startswith("sweep.") else 0
            rows = sample_cases(spec, np.arange(2))
            if effects_program and _effects_program(spec, controller, rows)[0] == base_cfg:
                batch.append((where, spec, rows, row, base_at))
                continue
            if key.startswith("sweep."):
                ci = engine.case_inputs(spec, rows)
                col = np.asarray(getattr(ci, key[len("sweep."):]))
                assert col[0] != col[1], where
            else:
                assert not _same(_engine_view(spec), base), f"inert and accepted: {where}"
            viewed += 1
    ran = sum(1 for b in batch if b[3] is not None)
    assert refused > 0 and viewed > 0 and ran > 0
    cfg, ci = _batch([(sp, r) for _, sp, r, _, _ in batch], controller)
    hist, _ = loop.simulate(ci, cfg, table)
    thrust, u = np.asarray(hist.thrust), np.asarray(hist.u)
    starts = np.cumsum([0] + [len(r) for _, _, r, _, _ in batch])
    for j, (where, _, _, row, base_at) in enumerate(batch):
        if row is None:
            continue
        i, b = starts[j] + row, starts[base_at] + row
        same = np.array_equal(thrust[i], thrust[b], equal_nan=True) and \
            np.array_equal(u[i], u[b])
        assert not same, f"accepted, and the run is bitwise the base's: {where}"


def test_declared_reads_against_the_loop(table):
    """The slow twin: per-case changes in one batch of the effects program (a ramp with the
    actuator, 40 steps) against the declarations, per controller kind (one program each)."""
    raw = _raw("pi", {"trajectory": "ramp", "actuator": True, "faults": ["effectiveness"]})
    raw.update(steps=40, cases=1, convergence={"window": 10})
    raw["params"] = {"altitude_end_m": 32000.0, "fault_step": 20.0, "fault_ke": 0.2}
    base_spec = S.resolve(raw)
    cases = sample_cases(base_spec, np.arange(1))
    rows = cases.iloc[[0] * 8].reset_index(drop=True)
    # 0 base | 1 lam | 2 R_1 | 3 R_theta | 4 sigma_v | 5 bounds frozen | 6 model x 2 | 7 fault
    rows.loc[1, "lam"] = 0.95
    rows.loc[2, "R_1"] = 10.0
    rows.loc[3, "R_theta"] = 1.0
    rows.loc[4, "sigma_v"] = 5e-2
    from sfrj import loop

    for controller in ("dmac-incr-affine", "pi", "pi-raw"):
        spec = dict(base_spec, controller=controller)
        cfg, ci = engine.program(spec, controller, rows.assign(controller=controller))
        eff = ci.effects
        follow = np.ones(8, bool)
        follow[5] = False
        nominal = np.ones(8, bool)
        nominal[6] = False
        ke = np.ones(8)
        ke[7] = 0.2
        fstep = np.full(8, np.inf)
        fstep[7] = 20.0
        ci = dataclasses.replace(ci, effects=dataclasses.replace(eff,
            follow=jax.numpy.asarray(follow), bounds_nominal=jax.numpy.asarray(nominal),
            model_alpha=eff.model_alpha * np.where(nominal, 1.0, 2.0),
            fault_ke=jax.numpy.asarray(ke), fault_step=jax.numpy.asarray(fstep)))
        hist, _ = loop.simulate(ci, cfg, table)
        u = np.asarray(hist.u)
        ccfg = PRESETS[controller]
        reads = type(ccfg).case_params
        for i, name in ((1, "lam"), (2, "R_1"), (3, "R_theta"), (4, "sigma_v")):
            same = np.array_equal(u[i], u[0])
            assert same == (name not in reads), (controller, name)
        assert np.array_equal(u[5], u[0]) == (not ccfg.follows_bounds()), (controller, "follow")
        assert np.array_equal(u[6], u[0]) == (not ccfg.uses_bounds), (controller, "model")
        # the effectiveness fault (actuator on): the same run up to the fault step, then not
        thrust = np.asarray(hist.thrust)
        assert np.array_equal(thrust[7, :20], thrust[0, :20])
        assert not np.allclose(thrust[7, 20:], thrust[0, 20:], rtol=1e-6), controller


def test_grid_refuses_only_what_no_cell_uses():
    raw = _raw("dmac", None)
    del raw["cases"], raw["controller"]
    raw["steps"] = 60
    raw["convergence"] = {"window": 10}
    raw["grid"] = {"draws": 2, "controller": ["pi", "dmac"]}
    S.resolve(S.apply_overrides(raw, {"params.R_1": 2.0}))             # dmac cells read it
    with pytest.raises(Inert, match="no cell"):
        S.resolve(S.apply_overrides(dict(raw, grid={"draws": 2, "controller": ["pi", "pi-raw"]}),
                                    {"params.R_1": 2.0}))
    with pytest.raises(Inert) as exc:                                  # an axis no cell uses
        S.resolve(dict(raw, controller="pi", grid={"draws": 2, "params": {"R_1": [1.0, 2.0]}}))
    assert exc.value.field.startswith("grid.params.R_1[")
    spec = S.resolve(dict(raw, controller="pi"))  # the base may give an axis's key
    assert S.overridden_by_grid(spec, ["params.R_2", "controller"]) == "controller"
    assert S.overridden_by_grid(spec, ["params.R_2"]) is None


def test_study_sweeps_reach_their_controllers():
    """Every sweep of the study (and of its PI family and the dmac-incr-lag run) resolves, or
    is one the study skips as unreached; the effectiveness fault has the actuator on; with
    --steps 200 the faults sit at step 100."""
    ctrls = list(study.DEFAULT_CONTROLLERS)
    for eff in study.EFFECTS:
        assert study._unreached(study.effect_spec(eff, ctrls, 2, 1000)) is None, eff
        assert study._unreached(study.effect_spec(eff, ["dmac-incr-lag"], 2, 1000)) is None, eff
        fam = study._unreached(study.family_spec(eff, 2, 1000))
        assert fam is None or eff == "wrong-model", (eff, fam)
    spec = S.resolve(study.effect_spec("effectiveness-fault", ctrls, 2, 1000))
    assert spec["effects"]["actuator"] is True
    short = S.resolve(study.effect_spec("throat-fault", ctrls, 2, 200))
    assert short["params"]["fault_step"] == {"dist": "fixed", "value": 100.0}
    assert "step 100" in short["description"]


@pytest.mark.parametrize("argv, field", [
    # finding 1: the effectiveness fault without the actuator
    (["campaign", "run", "step", "--set", 'effects.faults=["effectiveness"]', "--set",
      "params.fault_ke=0.2", "--set", "params.fault_step=100"], "effects.faults[0]"),
    (["campaign", "run", "step", "--set", 'effects.faults=["stuck"]'], "effects.faults[0]"),
    # a fault at or after the last step
    (["campaign", "run", "faults", "--set", "steps=200"], "params.fault_step"),
    (["campaign", "run", "step", "--set", "effects.actuator_delay_steps=2"],
     "effects.actuator_delay_steps"),
    (["campaign", "run", "step", "--set", "effects.sensor_delay_steps=[0,0,1]"],
     "effects.sensor_delay_steps"),
    (["campaign", "run", "step", "--set", 'effects.bounds="frozen"'], "effects.bounds"),
    (["campaign", "run", "step", "--set", "effects.knots=5"], "effects.knots"),
    (["campaign", "run", "step", "--controller", "dmac-incr", "--set",
      "controller_options.gain_scale=0.5"], "controller_options.gain_scale"),
    (["campaign", "run", "step", "--controller", "pi", "--set", 'controller_options.gain="sda"'],
     "controller_options.gain"),
    (["campaign", "run", "step", "--controller", "pi", "--set", "params.lam=0.99"],
     "params.lam"),
    (["campaign", "run", "sensitivity", "--controller", "pi"], "sweep."),
    (["campaign", "run", "step", "--jobs", "2"], "--jobs"),
    # a flag or --set that a grid axis overrides in every cell
    (["campaign", "run", "grid-r1-r2", "--set", "params.R_1=2.0"], "--set params.R_1"),
    (["campaign", "run", "grid-r1-r2", "--controller", "pi"], "grid.params.R_1"),
    (["campaign", "run", "step", "--backend", "dask", "--scheduler", "127.0.0.1:1", "--jobs",
      "2"], "--jobs"),
    (["plant", "--k-e", "2"], "--k-e"),
    (["plant", "--plot", "x.png"], "--plot"),
    (["plant", "--tau-a-s", "0.1"], "--tau-a-s"),
    (["plant", "--kappa-m2-s", "1e-7"], "--kappa-m2-s"),
    (["plant", "--step-response", "--r0-mm", "50"], "--r0-mm"),
    (["study", "adaptation", "--out", "OUT", "--jobs", "2"], "--jobs"),
])
def test_inert_flags_and_keys_exit_2(argv, field, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = [str(tmp_path / "o") if a == "OUT" else a for a in argv]
    if argv[:2] == ["campaign", "run"]:
        argv += ["--out", str(tmp_path / "o")]
    rc = main_rc(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert field in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists() and not (tmp_path / "x.png").exists()


def test_noise_variance_reaches_every_kind():
    """``controller_options.noise_variance`` is a field of every controller config, and every
    kind adds the excitation: it reaches the loop's configuration for each (before, only the
    ``dmac`` kind's)."""
    for name, ccfg in PRESETS.items():
        raw = _raw(name, None)
        raw["controller_options"] = {"noise_variance": not ccfg.noise_variance}
        cfg = engine.loop_config(S.resolve(raw), name)
        assert cfg.controller.noise_variance is (not ccfg.noise_variance), name


def test_plot_case_needs_a_history_figure(tmp_path, capsys):
    from campaigns import api

    c = api.run(S.load("step", {"steps": 60, "convergence.window": 10, "histories": "none"}),
                out=tmp_path / "c", progress=False)
    rc = main_rc(["plot", str(c.root), "--kind", "ecdf", "--case", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "--case" in err and len(err.strip().splitlines()) == 1
    assert not (c.root / "figures" / "ecdf.png").exists()
    assert json.loads((c.root / "manifest.json").read_text())["spec"]["steps"] == 60


# ----------------------------------------------------------------------------- issue 33, item 5

_TABLE = [[0.0, 30000.0, 3.25], [1.0, 31000.0, 3.3]]


@pytest.mark.parametrize("over, field", [
    # a fault at its identity magnitude (fault_ke 1, fault_throat 0: the defaults)
    ({"effects.actuator": True, "effects.faults": ["effectiveness"], "params.fault_step": 20.0},
     "effects.faults[0]"),
    ({"effects.faults": ["throat"], "params.fault_step": 20.0}, "effects.faults[0]"),
    ({"effects.faults": ["throat"], "params.fault_step": 20.0,
      "params.fault_throat": {"dist": "uniform", "lo": 0.0, "hi": 0.0}}, "effects.faults[0]"),
    # a ramp that ends where it starts, and the knots and bounds given with it
    ({"effects.trajectory": "ramp"}, "effects.trajectory"),
    ({"effects.trajectory": "ramp", "params.altitude_m": 25000.0,
      "params.altitude_end_m": 25000.0, "params.mach_end": 3.25}, "effects.trajectory"),
    # the altitude and Mach a trajectory table overrides
    ({"effects.trajectory": "table", "effects.trajectory_table": _TABLE,
      "params.altitude_m": 25000.0}, "params.altitude_m"),
    ({"effects.trajectory": "table", "effects.trajectory_table": _TABLE, "mach": 3.0}, "mach"),
    # noise_variance without excitation
    ({"params.sigma_v": 0.0, "controller_options.noise_variance": False},
     "controller_options.noise_variance"),
    # the bounds' own model at the nominal values (found by the run-based criterion above)
    ({"effects.bounds_model": "model"}, "effects.bounds_model"),
])
def test_issue_33_inert_inputs_are_refused(over, field):
    raw = _raw("dmac", None)
    with pytest.raises(Inert) as exc:
        S.resolve(raw, over)
    assert exc.value.field == field, str(exc.value)


def test_issue_33_what_takes_effect_stays_accepted():
    raw = _raw("dmac", None)
    for over in ({"effects.actuator": True, "effects.faults": ["effectiveness"],
                  "params.fault_step": 20.0, "params.fault_ke": 0.5},
                 {"effects.faults": ["throat"], "params.fault_step": 20.0,
                  "params.fault_throat": {"dist": "uniform", "lo": -0.1, "hi": 0.0}},
                 {"effects.trajectory": "ramp", "params.mach_end": 3.0, "effects.knots": 5},
                 {"effects.trajectory": "ramp", "params.altitude_m": {"dist": "uniform",
                  "lo": 25000.0, "hi": 26000.0}, "params.altitude_end_m": 25000.0},
                 {"effects.trajectory": "table", "effects.trajectory_table": _TABLE},
                 # reachable-uniform draws its commands at altitude_m and mach
                 {"effects.trajectory": "table", "effects.trajectory_table": _TABLE,
                  "params.altitude_m": 25000.0, "mach": 3.0, "commands": {
                      "rule": "reachable-uniform", "n_commands": 1}},
                 {"params.sigma_v": 0.0, "controller_options.noise_variance": False,
                  "sweep.sigma_v": [0.0, 1e-3]},
                 {"effects.bounds_model": "model", "params.model_alpha": 5e-7}):
        S.resolve(raw, over)
    # the knots of a flat ramp are inert too (listed after the ramp itself)
    spec = S.resolve(raw, {"effects.trajectory": "ramp", "effects.knots": 5},
                     check_inert=False)
    assert [f for f, _, _ in S.inert_inputs(spec)] == ["effects.trajectory", "effects.knots"]


@pytest.mark.parametrize("argv, field", [
    (["campaign", "run", "step", "--set", 'effects.faults=["throat"]', "--set",
      "params.fault_step=100"], "effects.faults[0]"),
    (["campaign", "run", "step", "--set", 'effects.trajectory="ramp"'], "effects.trajectory"),
    (["campaign", "run", "climb-23-36", "--set", "params.sigma_v=0", "--set",
      "controller_options.noise_variance=false"], "controller_options.noise_variance"),
])
def test_issue_33_through_the_cli(argv, field, tmp_path, capsys):
    rc = main_rc([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, field, flag", [
    (["--set", "seed=3"], "--set seed", "--seed"),
    (["--set", "cases=50"], "--set cases", "--n"),
    (["--set", "chunk=10"], "--set chunk", "--n"),
    (["--set", "histories=all"], "--set histories", "histories"),
])
def test_issue_33_reliability_refuses_what_its_batches_overwrite(argv, field, flag, tmp_path,
                                                                 capsys):
    rc = main_rc(["reliability", "mc-alpha-eta", "--out", str(tmp_path / "o"), "--n", "100",
                  *argv])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and flag in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_issue_33_reliability_refuses_a_specs_own_seed_and_chunk(tmp_path):
    from campaigns.studies.reliability import run_reliability

    raw = S.load_raw("mc-alpha-eta")
    for key, value, flag in (("seed", 7, "--seed"), ("chunk", 20, "--p0")):
        with pytest.raises(Inert, match=flag) as exc:
            run_reliability(dict(raw, **{key: value}), tmp_path / key, n=100)
        assert exc.value.field == key
        assert not (tmp_path / key).exists()


def test_issue_33_tune_refuses_held_out_draws_equal_to_training(tmp_path, capsys):
    from campaigns.studies import tuner as tuning

    rc = main_rc(["tune", "step", "--controller", "pi-raw", "--out", str(tmp_path / "t"),
                  "--set", "steps=40", "--set", "convergence.window=10"])
    err = capsys.readouterr().err
    assert rc == 2 and "params" in err and "held-out" in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "t").exists()
    design = tmp_path / "d.csv"
    design.write_text("alpha\n4e-7\n5e-7\n")
    spec = S.resolve(dict(_raw("pi-raw", None), design=str(design), cases=2))
    with pytest.raises(Inert, match="held-out") as exc:
        tuning._check_holdout_draws(spec)
    assert exc.value.field == "design"
    tuning._check_holdout_draws(S.resolve(_raw("pi-raw", None)))  # alpha drawn: accepted
