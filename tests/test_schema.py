"""The declared spec schema (issue 21 item 1, docs/contracts.md §4.5): ``campaigns.specs.schema``.

- The published files are current: ``docs/spec.schema.json`` and the key table of
  docs/contracts.md §4.5 equal what the declaration generates now.
- The schema and the validator agree: every built-in spec (and each sweep of the adaptation
  study) is accepted by both ``campaigns.specs.spec.resolve`` and the JSON Schema as an editor reads
  it (``jsonschema``, draft 2020-12, against the published file); a generated set of bad
  inputs (each parameter just outside its range, a wrong type, each enum's wrong value, an
  unknown key at each level) is refused by both.
- The spec hashes of every built-in stay those stored in ``tests/data/spec_hashes.json``
  (written when the schema came in; results do not move by accident).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import pytest

from campaigns import specs as S
from campaigns.core.errors import BadInput
from campaigns.specs import schema
from campaigns.studies import adaptation as study

HASHES = Path(__file__).with_name("data") / "spec_hashes.json"
VALIDATOR = jsonschema.Draft202012Validator(json.loads(schema.SCHEMA_PATH.read_text()))


def test_published_files_are_current():
    assert schema.SCHEMA_PATH.read_text() == schema.json_schema_text(), \
        "docs/spec.schema.json is stale: python -m campaigns.specs.schema --write"
    text = schema.CONTRACTS_PATH.read_text()
    assert schema.contracts_with_table(text) == text, \
        "the key table of docs/contracts.md §4.5 is stale: python -m campaigns.specs.schema --write"
    jsonschema.Draft202012Validator.check_schema(VALIDATOR.schema)


def _raws():
    for name in S.builtin_names():
        yield name, S.load_raw(name)
    for eff in study.EFFECTS:
        yield f"study/{eff}", study.effect_spec(eff, list(study.DEFAULT_CONTROLLERS), 2, 1000)
        yield f"study/{eff}/family", study.family_spec(eff, 2, 1000)


def test_both_accept_every_builtin_and_study_spec():
    for name, raw in _raws():
        errors = [e.message for e in VALIDATOR.iter_errors(raw)]
        assert not errors, (name, errors[:3])
        if not (name.endswith("family") and "wrong-model" in name):  # not run (§4.3)
            S.resolve(copy.deepcopy(raw))  # the models' validation (campaigns.specs.model)


def _base() -> dict:
    return {"name": "x", "steps": 60, "convergence": {"window": 10}}


def _bad_inputs():
    """(what, raw) that campaigns.specs refuses, generated from the declared tables."""
    needs = {"actuator": {"actuator": True}, "fuel_lag": {"fuel_lag": True},
             "sensors": {"sensors": True}, "ramp": {"trajectory": "ramp"},
             "faults": {"actuator": True, "faults": ["effectiveness", "throat"]},
             "effectiveness": {"actuator": True, "faults": ["effectiveness"]},
             "throat": {"faults": ["throat"]}, "bounds_model": {"bounds_model": "model"}}
    rows = [(n, *r, None) for n, r in S.PARAMS.items()]
    rows += [(n, *r) for n, r in S.EFFECT_PARAMS.items()]
    for name, _default, lo, hi, lo_open, _unit, need in rows:
        for value, why in (((hi * 1.5 + 1) if hi is not None else None, "above"),
                           ((lo if lo_open else lo - abs(lo) * 0.5 - 1) if lo is not None
                            else None, "below"), ("x", "type")):
            if value is None:
                continue
            raw = _base()
            raw["params"] = {name: value}
            if need:
                raw["effects"] = dict(needs[need])
            yield f"params.{name} {why}", raw
            raw = copy.deepcopy(raw)
            raw["params"] = {name: {"dist": "uniform", "lo": value, "hi": value}} \
                if why != "type" else {name: {"dist": "normal", "mean": 1.0}}
            yield f"params.{name} law {why}", raw
    for key, bad in (("steps", 0), ("dt_s", 0.0), ("dt_s", 11.0), ("mach", 2.0),
                     ("controller", "nope"), ("equilibrium", "nope"), ("histories", "some"),
                     ("chunk", 0), ("seed", -1), ("cases", 0), ("format", 2), ("name", "a/b"),
                     ("stop_at_burnout", "yes"), ("unknown_key", 1)):
        yield f"{key} = {bad!r}", {**_base(), key: bad}
    for key, bad in (("trajectory", "zigzag"), ("bounds", "loose"), ("knots", 1),
                     ("actuator", "on"), ("actuator_delay_steps", 101),
                     ("sensor_delay_steps", [0, 0]), ("faults", ["nope"]),
                     ("bounds_model", "nope"), ("unknown_key", 1)):
        yield f"effects.{key} = {bad!r}", {**_base(), "effects": {key: bad}}
    for key, bad in (("gain", "lqr"), ("gain_scale", 0.0), ("input_lags", 9),
                     ("noise_variance", "yes"), ("unknown_key", 1)):
        yield f"controller_options.{key} = {bad!r}", {**_base(), "controller_options": {key: bad}}
    for key, bad in (("tol", 0.0), ("window", 0), ("unknown_key", 1)):
        yield f"convergence.{key} = {bad!r}", {**_base(), "convergence": {key: bad}}
    for cmd in ({"rule": "fixed", "values_N": []}, {"rule": "fixed", "values_N": [-1.0]},
                {"rule": "nope"}, {"rule": "reachable-uniform", "margin": 0.5},
                {"rule": "reachable-fraction", "fractions": [1.5]},
                {"rule": "fixed", "n_commands": 3}):
        yield f"commands = {cmd}", {**_base(), "commands": cmd}
    for st in ({"half_width": 0.0}, {"max_fail_rate": 1.0}, {"min_cases": 0, "half_width": 0.1},
               {"half_width": 0.1, "unknown_key": 1}):
        yield f"stopping = {st}", {**_base(), "stopping": st}
    yield "sweep over a non-sweepable param", {**_base(), "sweep": {"alpha": [1e-7]}}
    yield "sampling = nope", {**_base(), "sampling": "nope"}
    yield "qmc_replicates = 1", {**_base(), "sampling": "sobol", "qmc_replicates": 1}
    yield "grid without draws", {**_base(), "grid": {"controller": ["pi"]}}


def test_both_refuse_the_generated_bad_inputs():
    n = 0
    for what, raw in _bad_inputs():
        with pytest.raises(BadInput):
            S.resolve(copy.deepcopy(raw))
        assert not VALIDATOR.is_valid(raw), f"the JSON Schema accepts what sfrj refuses: {what}"
        n += 1
    assert n > 100


def test_builtin_spec_hashes_are_the_stored_ones():
    stored = json.loads(HASHES.read_text())
    now = {name: S.spec_hash(S.load(name)) for name in S.builtin_names()}
    assert now == stored
