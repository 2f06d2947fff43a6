"""The typed resolved spec (issue 33 item 1, campaigns/specs/model.py, docs/contracts.md §4):
the pydantic models are the validation, ``resolve`` returns a frozen typed object whose derived
values are computed in one place, and its plain dict is bit for bit the one the hand-written
resolver produced (the stored hashes of tests/data/spec_hashes.json are checked in
test_schema.py; here the corpus of built-in, study and hand-made specs against its own stored
canonical JSON is not possible without the old code, so the test holds the properties that
make the dict the same: recorded-only-where-given keys, float/int types, key sets)."""

from __future__ import annotations

import copy
import json
import pickle

import pytest
from pydantic import ValidationError

from campaigns import specs as S
from campaigns.core import BadInput, Inert
from campaigns.specs.model import Law, Node, ResolvedSpec


def test_resolve_returns_the_frozen_typed_spec():
    s = S.load("mc-alpha-eta")
    assert isinstance(s, ResolvedSpec)
    assert s.dt_s == 0.05 and s.convergence.window == 50 and s.commands.rule == "fixed"
    assert isinstance(s.params["alpha"], Law) and s.params["alpha"].std == 4.44e-8
    with pytest.raises(ValidationError):
        s.dt_s = 0.1                       # frozen: a resolved spec never changes in place
    with pytest.raises(ValidationError):
        s.convergence.tol = 0.5            # nor do its tables
    assert s.replace(seed=3).seed == 3 and s.seed == 0   # a changed copy instead


def test_the_mapping_view_is_the_plain_dict():
    """Every node reads like the dict of earlier versions; ``as_dict`` is that dict."""
    for name in S.builtin_names():
        s = S.load(name)
        d = s.as_dict()
        assert s == d and d == json.loads(json.dumps(d))            # JSON types only
        assert set(s) == set(d) and len(s) == len(d)
        for key, value in d.items():
            assert s[key] == value and s.get(key) == value
        assert s.get("nope") is None and "nope" not in s
        assert S.resolve(d) == s and S.resolve(s) is s              # resolves to itself
        assert S.canonical_json(s) == S.canonical_json(d)           # one hash for both views


def test_recorded_only_where_given():
    """Keys added after the format was first used appear only where given, so older specs
    keep their hash; floats stay floats where an integer was written."""
    s = S.resolve({"name": "x", "params": {"alpha": 4e-7, "tau_a_s": 0.1},
                   "effects": {"actuator": True},
                   "commands": {"values_N": [100]}})
    d = s.as_dict()
    for key in ("controller_options", "sweep", "stopping", "sampling", "design", "table",
                "grid", "correlation", "qmc_replicates", "saltelli"):
        assert key not in d
    assert "bounds_model" not in d["effects"] and "trajectory_table" not in d["effects"]
    assert "group" not in d["params"]["alpha"]
    assert d["commands"]["values_N"] == [100.0] and isinstance(d["commands"]["values_N"][0],
                                                               float)
    assert d["params"]["k_e"] == {"dist": "fixed", "value": 1.0}    # the active magnitudes
    assert "fault_ke" not in d["params"]                            # and no others


def test_derived_values_in_one_place():
    s = S.resolve({"name": "x", "cases": 10, "chunk": 4, "effects": {"actuator": True},
                   "params": {"alpha": {"dist": "normal", "mean": 4.44e-7, "std": 4e-8},
                              "tau_a_s": 0.1},
                   "commands": {"rule": "reachable-fraction", "fractions": [0.5]}})
    assert s.n_chunks == 3 and list(s.chunk_case_ids(2)) == [8, 9]
    assert s.n_chunks == S.n_chunks(s.as_dict())                  # a stored spec's dict too
    assert s.engine_columns[-4:] == ("tau_a_s", "rate_mm_s", "k_e", "command_fractions")
    assert s.random_params == ["alpha"]
    assert s.laws["alpha"].std() == pytest.approx(4e-8) and s.laws["eta_c"] is None
    assert s.convergence_text == S.convergence_text(s.as_dict())
    with pytest.raises(ValueError, match="auto"):
        _ = S.load("step").n_chunks                                 # chunk not fixed yet


def test_a_resolved_spec_pickles_to_itself():
    """Workers (joblib's loky, dask) receive the spec pickled: the per-parameter law models
    are module globals, so a spec round-trips, grids and designs included."""
    for name in ("grid-r1-r2", "faults", "mc-altitude-thrust", "sensitivity"):
        s = S.load(name)
        t = pickle.loads(pickle.dumps(s))
        assert isinstance(t, ResolvedSpec) and t == s and S.spec_hash(t) == S.spec_hash(s)
    cell = S.cell_spec(S.load("grid-r1-r2"), 5)
    assert pickle.loads(pickle.dumps(cell)) == cell


def test_the_models_are_the_schema():
    """The JSON Schema and the key table are generated from the model that validates."""
    from campaigns.specs import schema

    assert schema.Spec is ResolvedSpec
    props = schema.json_schema()["properties"]
    assert set(props) == set(ResolvedSpec.model_fields)
    assert props["dt_s"]["exclusiveMinimum"] == 0 and props["dt_s"]["maximum"] == 10


@pytest.mark.parametrize("raw, field, allowed", [
    ({"dt_s": 11.0}, "dt_s", "(0, 10] s"),
    ({"steps": 0}, "steps", "an integer >= 1"),
    ({"params": {"alpha": {"dist": "normal", "mean": 4e-7}}}, "params.alpha.std",
     "a number (required by dist='normal')"),
    ({"params": {"alpha": {"dist": "weibull"}}}, "params.alpha.dist", "one of normal"),
    ({"params": {"eta_c": 1.5}}, "params.eta_c", "(0, 1]"),
    ({"params": {"alpha": {"dist": "uniform", "lo": 4e-7, "hi": 1e-7}}}, "params.alpha.lo",
     "<= params.alpha.hi"),
    ({"commands": {"rule": "fixed", "values_N": [100.0, -1.0]}}, "commands.values_N[1]",
     "a number > 0 [N]"),
    ({"sweep": {"lam": [0.99, "x"]}}, "sweep.lam[1]", "a number"),   # a table's key kept
    ({"commands": {"rule": "nope"}}, "commands.rule", "one of fixed, reachable-uniform"),
    ({"commands": {"rule": "fixed", "n_commands": 3}}, "commands.n_commands",
     "one of the keys rule, segment_steps, values_N"),
    ({"commands": {"values_N": [1.0, 2.0], "segment_steps": [10, 20]}},
     "commands.segment_steps", "summing to steps=1000"),
    ({"effects": {"sensor_delay_steps": [0, 0, 101]}}, "effects.sensor_delay_steps[2]",
     "an integer in [0, 100] steps"),
    ({"effects": {"knots": 1}}, "effects.knots", "an integer in [2, 1000]"),
    ({"chunk": "many"}, "chunk", "an integer >= 1, or 'auto'"),
    ({"equilibrium": "nope"}, "equilibrium", "one of table, cantera"),
    ({"stopping": {"min_cases": 5}}, "stopping", "half_width and/or max_fail_rate"),
    ({"sweep": {"alpha": [1e-7]}}, "sweep.alpha", "a sweep over one of lam"),
    ({"params": {"k_e": 2.0}}, "params.k_e", "used only with effects.actuator = true"),
    ({"unknown": 1}, "unknown", "one of the keys cases, chunk, commands"),
    ({"format": 2}, "format", "1 (the spec format this code reads)"),
    ({"name": "a/b"}, "name", "a non-empty name without '/'"),
])
def test_errors_name_the_field_and_what_it_allows(raw, field, allowed):
    """The error contract (docs/contracts.md §4): one BadInput naming the dotted field and its
    allowed range, from pydantic's errors or a validator's own."""
    with pytest.raises(BadInput) as e:
        S.resolve({"name": "x", **copy.deepcopy(raw)})
    assert e.value.field == field, e.value
    assert allowed in e.value.allowed, e.value


def test_a_number_field_given_an_integer_reads_as_a_number():
    """The range text follows the field's type, not the value's: a fraction given as 2."""
    with pytest.raises(BadInput) as e:
        S.resolve({"name": "x", "commands": {"rule": "reachable-fraction",
                                             "fractions": [0.5, 2]}})
    assert (e.value.field, e.value.allowed) == ("commands.fractions[1]", "[0, 1]")


def test_inert_and_cross_field_rules_are_validators():
    with pytest.raises(Inert) as e:
        S.resolve({"name": "x", "controller": "pi", "params": {"lam": 0.99}})
    assert e.value.field == "params.lam"
    assert S.resolve({"name": "x", "steps": 60}).convergence.window == 50   # the window fits
    with pytest.raises(BadInput) as e:
        S.resolve({"name": "x", "steps": 40})
    assert e.value.field == "convergence.window"


def test_every_node_is_a_mapping():
    s = S.load("faults")
    stack = [s]
    while stack:
        n = stack.pop()
        assert isinstance(n, Node)
        for v in n.values():
            if isinstance(v, Node):
                stack.append(v)
            elif isinstance(v, dict):
                stack.extend(x for x in v.values() if isinstance(x, Node))
