"""The typed campaign spec (issue 33 item 1, docs/contracts.md §4): the pydantic v2 models that
*are* the validation of a spec, and the frozen resolved spec they produce.

One declaration, every product:

- :class:`ResolvedSpec` validates a raw TOML spec (after ``--set`` overrides) and is the resolved
  spec: every field carries its default once, nested tables are frozen typed nodes
  (:class:`Law`, :class:`Convergence`, the command rules, :class:`Effects`,
  :class:`ControllerOptions`, :class:`Stopping`, :class:`Correlation`, :class:`Grid`), and the
  derived values (chunk count and chunk case ids, the engine's columns, the random parameters,
  each law as a frozen ``scipy.stats`` distribution, the convergence text) are computed here;
- field constraints (types, ranges with units, allowed values, unknown keys) are pydantic's;
  rules between fields (a law's ``lo <= hi``, segments summing to ``steps``, the effect
  magnitudes their switches need, the designs, a controller file's values, the inert inputs)
  are validators beside their fields;
- ``docs/spec.schema.json`` and the key table of docs/contracts.md §4.5 are generated from these
  models (:mod:`campaigns.specs.schema`).

Every node is also a read-only mapping of its recorded keys (``spec["params"]["alpha"]["dist"]``,
``spec.get("effects")``, ``"grid" in spec``), so code that reads a resolved spec as the plain
``dict`` of earlier versions keeps working; :meth:`Node.as_dict` is that dict: what is hashed
(:func:`campaigns.specs.spec_hash`), what ``manifest.json`` stores, bit for bit the resolved dict
of the hand-written resolver this replaced (``tests/data/spec_hashes.json``). Keys added after
the spec format was first used (``group``, ``controller_options``, ``effects.bounds_model``,
the designs' keys, ``table``, ``stopping``) are recorded only where given (``None`` fields are
not recorded), so older specs keep their hash.

Errors: :func:`validate` turns pydantic's first error into :class:`~campaigns.core.BadInput`
naming the dotted field (``params.alpha.std``, ``commands.segment_steps[1]``) and what it allows;
a validator that knows better raises ``BadInput`` itself, which passes through unchanged.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import types
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    ValidationInfo,
    WithJsonSchema,
    create_model,
    field_validator,
    model_validator,
)

from sfrj.control import HEWER_MAX_NZ, PRESETS, dmac_incr
from sfrj.physics.effects import BOUNDS_MODELS, FAULTS
from sfrj.physics.params import MACH_0

from ..core import BadInput, Inert, UnknownKeys, interval
from ..model import plant_inputs
from ..model.controllers import read_controller_file, require
from .designs import SAMPLINGS, resolve_designs
from .fields import (
    CONTROLLER_OPTIONS,
    CONTROLLER_PARAMS,
    DISTS,
    EFFECT_DEFAULTS,
    EFFECT_PARAMS,
    EQUILIBRIA,
    GRID_KEYS,
    GRID_PREFIXES,
    HISTORIES,
    MARGIN_MODES,
    NEEDS,
    OPTION_HELP,
    PARAM_HELP,
    PARAMS,
    RULES,
    SAME_AS,
    SPEC_FORMAT,
    SWEEPABLE,
    SWITCH_TEXT,
    TRAJECTORIES,
    active_effect_params,
    chunk_case_ids,
    convergence_text,
    effect_needs,
    engine_columns,
    frozen,
    n_chunks,
    presets_where,
    random_params,
    support_is,
    support_max,
    type_name,
)
from .raw import apply_overrides

_CONFIG = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False)


def plain(x):
    """``x`` with every node as its plain ``dict`` (:meth:`Node.as_dict`), lists and tuples as
    lists: JSON-ready."""
    if isinstance(x, Node):
        return x.as_dict()
    if isinstance(x, Mapping):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    return x


def _meta(description: str, *, role: str, unit: str = "", needs: str = "") -> dict:
    """A field's description and the key table's columns (docs/contracts.md §4.5)."""
    extra = {"role": role}
    if unit:
        extra["unit"] = unit
    if needs:
        extra["needs"] = needs
    return {"description": description, "json_schema_extra": extra}


class Node(BaseModel, Mapping):
    """A frozen spec table: typed attributes, and a read-only mapping of its recorded keys
    (the fields that are not ``None``)."""

    model_config = _CONFIG

    def as_dict(self) -> dict:
        """The table as a plain ``dict`` of its recorded keys, in declaration order."""
        return {k: plain(v) for k, v in self.__dict__.items() if v is not None}

    def __getitem__(self, key):
        v = self.__dict__.get(key) if isinstance(key, str) else None
        if v is None:
            raise KeyError(key)
        return v

    def __iter__(self):
        return (k for k, v in self.__dict__.items() if v is not None)

    def __len__(self) -> int:
        return sum(v is not None for v in self.__dict__.values())

    def __contains__(self, key) -> bool:
        return isinstance(key, str) and self.__dict__.get(key) is not None

    def __eq__(self, other) -> bool:
        if isinstance(other, Mapping):
            return self.as_dict() == plain(other)
        return NotImplemented

    def __hash__(self) -> int:
        return hash(json.dumps(self.as_dict(), sort_keys=True))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.as_dict()!r})"

    def replace(self, **changes):
        """A copy with ``changes`` (already valid values: no validation is run)."""
        return self.model_copy(update=changes)


def _set(node: Node, **values) -> None:
    """Set fields of a node that is still being validated (its own validators only: a resolved
    spec is frozen once :func:`validate` returns it)."""
    for k, v in values.items():
        object.__setattr__(node, k, v)


# ----------------------------------------------------------------------------- laws


class Law(Node):
    """A resolved parameter law: ``fixed`` (value), ``normal`` (mean, std), ``truncnorm``
    (mean, std, lo, hi), ``uniform`` (lo, hi), ``lognormal`` (median, sigma), ``beta`` (a, b,
    lo, hi), ``triangular`` (lo, mode, hi), ``choice`` (values, weights), or ``same_as`` another
    parameter's draw; a random law may carry ``group`` (cases G j .. G j + G - 1 share draw j).
    :func:`campaigns.specs.frozen` is each law's ``scipy.stats`` distribution."""

    dist: str


def _number(lo, hi, lo_open: bool):
    kw = {}
    if lo is not None:
        kw["gt" if lo_open else "ge"] = lo
    if hi is not None:
        kw["le"] = hi
    return Annotated[float, Field(**kw)]


_GROUP = Annotated[int, Field(ge=1, description="cases G j .. G j + G - 1 share draw j")]
_STD = Annotated[float, Field(ge=0)]
_POS = Annotated[float, Field(gt=0)]
#: the law models of each parameter, by name (module globals, so that specs pickle)
LAWS: dict[str, dict[str, type[Law]]] = {}


def _law_checks(name: str):
    field = f"params.{name}"

    def check(self):
        d = self.__dict__
        if "lo" in d and d["lo"] > d["hi"]:
            raise BadInput(f"{field}.lo", d["lo"], f"<= {field}.hi = {d['hi']:g}")
        if d["dist"] == "truncnorm" and not d["lo"] <= d["mean"] <= d["hi"]:
            # scipy's truncnorm is fine with the mean outside, but it is almost always a typo
            raise BadInput(f"{field}.mean", d["mean"], f"[{d['lo']:g}, {d['hi']:g}] (lo..hi)")
        if d["dist"] == "triangular" and not d["lo"] <= d["mode"] <= d["hi"]:
            raise BadInput(f"{field}.mode", d["mode"], f"[{d['lo']:g}, {d['hi']:g}] (lo..hi)")
        if d["dist"] == "choice" and d["weights"] is not None and \
                len(d["weights"]) != len(d["values"]):
            raise BadInput(f"{field}.weights", plain(d["weights"]),
                           f"{len(d['values'])} weights > 0 (one per value)")
        return self

    return model_validator(mode="after")(check)


def _law_models(name: str, lo, hi, lo_open: bool) -> dict[str, type[Law]]:
    num = _number(lo, hi, lo_open)
    spec = {
        "fixed": {"value": (num, ...)},
        "normal": {"mean": (num, ...), "std": (_STD, ...), "group": (_GROUP | None, None)},
        "truncnorm": {"mean": (num, ...), "std": (_STD, ...), "lo": (num, ...),
                      "hi": (num, ...), "group": (_GROUP | None, None)},
        "uniform": {"lo": (num, ...), "hi": (num, ...), "group": (_GROUP | None, None)},
        "lognormal": {"median": (num, ...), "sigma": (_STD, ...),
                      "group": (_GROUP | None, None)},
        "beta": {"a": (_POS, ...), "b": (_POS, ...), "lo": (num, ...), "hi": (num, ...),
                 "group": (_GROUP | None, None)},
        "triangular": {"lo": (num, ...), "mode": (num, ...), "hi": (num, ...),
                       "group": (_GROUP | None, None)},
        "choice": {"values": (Annotated[list[num], Field(min_length=1)], ...),
                   "weights": (Annotated[list[_POS], Field(min_length=1)] | None, None),
                   "group": (_GROUP | None, None)},
    }
    if name in SAME_AS:
        spec["same_as"] = {"param": (Literal[SAME_AS[name]], ...)}
    out = {}
    for dist, fields in spec.items():
        cls_name = f"Law_{name}_{dist}"
        with warnings.catch_warnings():
            # choice's field "values" shadows Mapping.values (on a choice law, law.values is
            # the list: read laws by key, law["values"], as every caller does)
            warnings.filterwarnings("ignore", r'Field name "values" .* shadows', UserWarning)
            cls = create_model(cls_name, __base__=Law, __module__=__name__,
                               __validators__={"check": _law_checks(name)},
                               dist=(Literal[dist], ...), **fields)
        globals()[cls_name] = cls
        out[dist] = cls
    return out


def _law_tag(v) -> str | None:
    if isinstance(v, Law):
        return v.dist
    if isinstance(v, dict):
        d = v.get("dist", "fixed" if "value" in v else None)
        return d if isinstance(d, str) else None
    return "number"


def _law_field(name: str, lo, hi, lo_open: bool, unit: str, default, needs: str):
    """A parameter's field: a number (a fixed law) or a law table, every number inside the
    parameter's range."""
    models = LAWS[name] = _law_models(name, lo, hi, lo_open)
    fixed = models["fixed"]
    number = Annotated[_number(lo, hi, lo_open), Tag("number")]
    members = [number] + [Annotated[m, Tag(d)] for d, m in models.items()]
    law = Annotated[Union[tuple(members)],  # noqa: UP007 - a runtime union of created models
                    Discriminator(_law_tag, custom_error_type="law_dist",
                                  custom_error_message="unknown dist")]

    def to_law(v):
        return fixed(dist="fixed", value=v) if isinstance(v, float) else v

    rng = interval(lo, hi, lo_open, unit)
    return (Annotated[law, AfterValidator(to_law)] | None,
            Field(None, **_meta(f"{PARAM_HELP[name]}: a number or a law in {rng} "
                                f"[default {default:g}]", role="data", unit=unit, needs=needs)))


def _params_model():
    fields = {}
    for name, (default, lo, hi, lo_open, unit) in PARAMS.items():
        fields[name] = _law_field(name, lo, hi, lo_open, unit, default,
                                  NEEDS.get(f"params.{name}", ""))
    for name, (default, lo, hi, lo_open, unit, _switch) in EFFECT_PARAMS.items():
        fields[name] = _law_field(name, lo, hi, lo_open, unit, default, NEEDS[f"params.{name}"])
    return create_model("Params", __base__=Node, __module__=__name__, **fields)


Params = _params_model()


def fixed_law(name: str, value: float) -> Law:
    """The fixed law of parameter ``name`` at ``value``."""
    return LAWS[name]["fixed"](dist="fixed", value=float(value))


# ----------------------------------------------------------------------------- tables


class Convergence(Node):
    """``[convergence]``: the band and the window (docs/contracts.md §4)."""

    tol: Annotated[float, Field(gt=0)] = Field(
        0.01, **_meta("relative band |F - r| <= tol r", role="run"))
    window: Annotated[int, Field(ge=1)] = Field(
        50, **_meta("last steps of every segment that must lie in the band (<= the shortest "
                    "segment)", role="run", unit="steps"))


def _segments():
    """``commands.segment_steps`` (every rule has it)."""
    return Field(None, **_meta("steps per segment, summing to steps [one segment per command, "
                               "equal lengths]", role="data", unit="steps"))


_SEGMENTS = list[Annotated[int, Field(ge=1)]] | None


class Commands(Node):
    """A command profile: ``rule`` and its keys, ``segment_steps`` filled in."""


class CommandsFixed(Commands):
    rule: Literal["fixed"] = "fixed"
    values_N: list[Annotated[float, Field(gt=0)]] = Field(
        [100.0], min_length=1, **_meta("one command per segment", role="data", unit="N"))
    segment_steps: _SEGMENTS = _segments()


class CommandsUniform(Commands):
    rule: Literal["reachable-uniform"]
    n_commands: Annotated[int, Field(ge=1)] = Field(
        5, **_meta("commands per case, each uniform in the reachable range less the margin",
                   role="data"))
    margin: Annotated[float, Field(ge=0, lt=0.5)] = Field(
        0.05, **_meta("cut at each end of the reachable range, read per margin_mode",
                      role="data"))
    margin_mode: Literal[MARGIN_MODES] = Field(  # type: ignore[valid-type]
        "width", **_meta("width: m of the range's width; relative: (1 + m) F_min, (1 - m) F_max",
                         role="data"))
    segment_steps: _SEGMENTS = _segments()


class CommandsFraction(Commands):
    rule: Literal["reachable-fraction"]
    fractions: list[Annotated[float, Field(ge=0, le=1)]] = Field(
        ..., min_length=1, **_meta("one fraction of the reachable range per segment (along "
                                   "the trajectory)", role="data"))
    segment_steps: _SEGMENTS = _segments()


def _rule_tag(v):
    if isinstance(v, Commands):
        return v.rule
    if isinstance(v, dict):
        r = v.get("rule", "fixed")
        return r if isinstance(r, str) else None
    return None


CommandRules = Annotated[
    Annotated[CommandsFixed, Tag("fixed")] | Annotated[CommandsUniform, Tag("reachable-uniform")]
    | Annotated[CommandsFraction, Tag("reachable-fraction")],
    Discriminator(_rule_tag, custom_error_type="rule", custom_error_message="unknown rule")]


def _effects_field(key, desc, role="program", **kw):
    return Field(EFFECT_DEFAULTS.get(key), **_meta(desc, role=role,
                                                   needs=NEEDS.get(f"effects.{key}", ""), **kw))


_DELAY = Annotated[int, Field(ge=0, le=100)]


class Effects(Node):
    """``[effects]`` (docs/dynamics.md): every switch filled in; ``bounds_model`` and
    ``trajectory_table`` recorded only where given."""

    trajectory: Literal[TRAJECTORIES] = _effects_field(  # type: ignore[valid-type]
        "trajectory", "flight path: constant, a ramp (altitude_end_m, mach_end) or a table")
    bounds: Literal["follow", "frozen"] = _effects_field(
        "bounds", "normalization bounds along the trajectory, or frozen at step 0", role="data")
    knots: Annotated[int, Field(ge=2, le=1000)] = _effects_field(
        "knots", "steps where the bounds and reachable ranges are evaluated along a trajectory")
    actuator: bool = _effects_field(
        "actuator", "the cowl actuator (lag, rate limit, effectiveness)", role="data")
    actuator_delay_steps: _DELAY = _effects_field(
        "actuator_delay_steps", "pure delay of the cowl command (up to 4 in one program; more "
        "doubles its buffer)", unit="steps")
    fuel_lag: bool = _effects_field("fuel_lag", "fuel thermal lag", role="data")
    sensors: bool = _effects_field("sensors", "sensor lag, delay and noise")
    sensor_delay_steps: Annotated[list[_DELAY], Field(min_length=3, max_length=3)] = \
        _effects_field("sensor_delay_steps", "delays of p_t4, X_CO, thrust", unit="steps")
    faults: list[Literal[FAULTS]] = _effects_field(  # type: ignore[valid-type]
        "faults", "faults from fault_step on", role="data")
    bounds_model: Literal[BOUNDS_MODELS] | None = Field(  # type: ignore[valid-type]
        None, **_meta("the normalization bounds' combustion model [nominal]", role="data",
                      needs=NEEDS.get("effects.bounds_model", "")))
    trajectory_table: list[Annotated[list[float], Field(min_length=3, max_length=3)]] | None = \
        Field(None, **_meta("rows [t_s, altitude_m, mach], t_s from 0 up", role="data",
                            needs='effects.trajectory = "table"'))

    @field_validator("faults")
    @classmethod
    def _sorted_faults(cls, v):
        return sorted(set(v), key=FAULTS.index)

    @model_validator(mode="after")
    def _table(self):
        field = "effects.trajectory_table"
        rows = self.trajectory_table
        if self.trajectory != "table":
            if rows is not None:
                raise BadInput(field, "<table>", 'only with trajectory = "table"')
            return self
        if not rows:
            raise BadInput(field, rows, "a list of [t_s, altitude_m, mach] rows, t_s from 0 up")
        lo_h, hi_h = (x * 1e3 for x in plant_inputs.ALTITUDE_KM)
        for i, (t, h, m) in enumerate(rows):
            if not lo_h <= h <= hi_h:
                raise BadInput(f"{field}[{i}].altitude_m", h, interval(lo_h, hi_h, unit="m"))
            if not plant_inputs.MACH[0] <= m <= plant_inputs.MACH[1]:
                raise BadInput(f"{field}[{i}].mach", m, interval(*plant_inputs.MACH))
            if (i == 0 and t != 0.0) or (i > 0 and t <= rows[i - 1][0]):
                raise BadInput(f"{field}[{i}].t_s", t, "0 for the first row, then increasing [s]")
        return self


def _option_type(key):
    t, allowed = CONTROLLER_OPTIONS[key]
    typ: Any = {bool: bool, str: str, float: float, int: int}[t]
    if allowed is not None:
        typ = Literal[allowed]  # type: ignore[valid-type]
    if key == "gain_scale":
        typ = Annotated[float, Field(gt=0)]
    if key in ("input_lags", "output_lags"):
        typ = Annotated[int, Field(ge=1, le=dmac_incr.MAX_LAGS)]
    role = "data" if key == "gain_scale" else "program"
    return (typ | None, Field(None, **_meta(OPTION_HELP[key], role=role,
                                            needs=NEEDS[f"controller_options.{key}"])))


def _check_lags(self):
    """``input_lags`` / ``output_lags`` (dmac-incr, docs/controller.md §13.4): with ``gain =
    "hewer"`` (the default) a realized state of at most HEWER_MAX_NZ = 3 output_lags +
    input_lags - 1 states."""
    o = self.as_dict()
    n_z = 3 * o.get("output_lags", 1) + o.get("input_lags", 1) - 1
    if o.get("gain", "hewer") == "hewer" and n_z > HEWER_MAX_NZ:
        key = "input_lags" if "input_lags" in o else "output_lags"
        raise BadInput(f"controller_options.{key}", o[key],
                       f"3 output_lags + input_lags - 1 <= {HEWER_MAX_NZ} with gain = "
                       "'hewer' (or controller_options.gain = 'sda')")
    return self


ControllerOptions = create_model(
    "ControllerOptions", __base__=Node, __module__=__name__,
    __validators__={"lags": model_validator(mode="after")(_check_lags)},
    **{key: _option_type(key) for key in CONTROLLER_OPTIONS})


class Stopping(Node):
    """``[stopping]`` (docs/studies.md §5): at least one rule, ``min_cases`` and ``every``
    filled in."""

    half_width: Annotated[float, Field(gt=0, le=0.5)] | None = Field(
        None, **_meta("half_width: (0, 0.5]", role="run"))
    max_fail_rate: Annotated[float, Field(gt=0, lt=1)] | None = Field(
        None, **_meta("max_fail_rate: (0, 1)", role="run"))
    min_cases: Annotated[int, Field(ge=1)] = Field(
        100, **_meta("min_cases: an integer >= 1", role="run"))
    every: Annotated[int, Field(ge=1)] = Field(50, **_meta("every: an integer >= 1", role="run"))

    @model_validator(mode="after")
    def _a_rule(self):
        if self.half_width is None and self.max_fail_rate is None:
            raise BadInput("stopping", self.as_dict(),
                           "a table with half_width and/or max_fail_rate")
        return self


class Correlation(Node):
    """``[correlation]``: a Gaussian copula over random params (docs/studies.md §2)."""

    params: list[str] = Field(..., **_meta("random params, each once", role="data"))
    matrix: list[list[float]] = Field(..., **_meta("symmetric, unit diagonal, positive "
                                                   "definite", role="data"))


with warnings.catch_warnings():  # an axis's `values` is its key in the stored spec
    warnings.simplefilter("ignore", UserWarning)

    class Axis(Node):
        """One axis of a resolved grid: its dotted key, its case-table column, its values."""

        key: str
        name: str
        values: list


class Grid(Node):
    """A resolved ``[grid]`` (docs/studies.md §1): the axes (C order, the last fastest) and the
    draws per cell."""

    axes: list[Axis]
    draws: Annotated[int, Field(ge=1)]


#: what a TOML ``[grid]`` looks like (the JSON Schema's view; resolve turns it into a Grid)
_GRID_INPUT = {
    "type": "object", "required": ["draws"], "additionalProperties": True,
    "description": "``draws`` and the axes: ``KEY = [values]`` over a top-level key (controller, "
                   "mach, dt_s, equilibrium) or a dotted key under params., effects., "
                   "controller_options., commands. (nested tables allowed)",
    "properties": {"draws": {"type": "integer", "minimum": 1,
                             "description": "random draws per cell (common random numbers)",
                             "role": "run"}}}


# ----------------------------------------------------------------------------- the spec

class ResolvedSpec(Node):
    """A campaign spec (docs/contracts.md §4), validated and resolved: what the engine, the
    runner and every study read, what is hashed and what the manifest stores."""

    format: Literal[SPEC_FORMAT] = Field(SPEC_FORMAT, **_meta(  # type: ignore[valid-type]
        "the spec format this code reads", role="run"))
    name: Annotated[str, Field(pattern=r"^[^/]+$")] = Field("campaign", **_meta(
        "campaign name [the file stem]", role="run"))
    description: str = Field("", **_meta("one line", role="run"))
    cases: Annotated[int, Field(ge=1)] = Field(1, **_meta(
        "number of cases (a sweep: its points; a design: its rows)", role="run"))
    seed: Annotated[int, Field(ge=0)] = Field(0, **_meta(
        "campaign seed: case streams derive from (seed, case_id)", role="data"))
    steps: Annotated[int, Field(ge=1)] = Field(1000, **_meta(
        "controller steps per case", role="program", unit="steps"))
    dt_s: Annotated[float, Field(gt=0, le=10)] = Field(0.05, **_meta(
        "controller sample time", role="program", unit="s"))
    mach: Annotated[float, Field(ge=plant_inputs.MACH[0], le=plant_inputs.MACH[1])] = Field(
        MACH_0, **_meta("flight Mach number", role="data"))
    controller: Annotated[str, WithJsonSchema({"anyOf": [
        {"enum": list(PRESETS)}, {"type": "string", "pattern": r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$"},
        {"type": "string", "pattern": r"\.toml$"}]})] = Field("dmac", **_meta(
            "controller preset (sfrj.control.PRESETS), module:NAME of your own (only when named "
            "with --controller on the command line; an installed sfrj.controllers entry point's "
            "name is accepted by sfrj too, docs/own-controller.md), or a controller file "
            "FILE.toml (numbers, written by sfrj tune, docs/tuning.md §4)", role="program"))
    equilibrium: Literal[EQUILIBRIA] = Field("table", **_meta(  # type: ignore[valid-type]
        "the shipped (or a user's) table, or direct Cantera", role="program"))
    histories: Literal[HISTORIES] = Field("all", **_meta(  # type: ignore[valid-type]
        "keep the per-step histories", role="run"))
    chunk: Annotated[int, Field(ge=1)] | Literal["auto"] = Field("auto", **_meta(
        "cases per chunk (the batch shape: one program per size), or auto from the memory",
        role="program"))
    stop_at_burnout: bool = Field(False, **_meta(
        "the run ends at burnout (then the end of the last segment, not a failure)",
        role="run"))
    convergence: Convergence = Field(default_factory=Convergence)
    effects: Effects | None = None
    params: Params = Field(default_factory=dict, validate_default=True)
    commands: CommandRules = Field(default_factory=dict, validate_default=True, **_meta(
        "the command profile", role="data"))
    controller_options: ControllerOptions | None = None
    sweep: dict[Literal[SWEEPABLE], list[float]] | None = Field(  # type: ignore[valid-type]
        None, **_meta("one-at-a-time sweep: case i runs point i mod n_points", role="data",
                      needs=NEEDS["sweep"]))
    design: str | dict | None = Field(None, **_meta(
        "explicit design (.parquet or .csv, relative to the spec file)", role="data"))
    sampling: Literal[SAMPLINGS] | None = Field(None, **_meta(  # type: ignore[valid-type]
        "how the random params are drawn", role="data"))
    qmc_replicates: Annotated[int, Field(ge=2)] | None = Field(None, **_meta(
        "independent scramblings", role="data", needs='sampling = "sobol" or "lhs"'))
    saltelli: dict | None = Field(None, **_meta(
        "derived by sfrj: {N, names, calc_second_order}", role="data",
        needs='sampling = "saltelli"'))
    correlation: Correlation | None = Field(None, **_meta(
        "Gaussian copula over random params", role="data"))
    table: str | None = Field(None, **_meta(
        "a user's table file (relative to the spec file)", role="data", needs=NEEDS["table"]))
    stopping: Stopping | None = Field(None, **_meta(
        "adaptive stopping on the convergence rate", role="run"))
    grid: Annotated[Grid | None, WithJsonSchema(_GRID_INPUT)] = Field(None, **_meta(
        "a grid campaign: cells x draws", role="run"))

    # ---- validators beside their fields

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        if not v:
            raise BadInput("name", v, "a non-empty name without '/'")
        return v

    @field_validator("chunk", mode="before")
    @classmethod
    def _chunk(cls, v):
        # 'auto' is fixed by the runner (campaigns.execution.runner.resolve_chunk)
        if v != "auto" and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise BadInput("chunk", v, "an integer >= 1, or 'auto'")
        return v

    @field_validator("controller")
    @classmethod
    def _controller(cls, v):
        # a preset, an installed entry point, or a module:NAME this process was given on its
        # command line: a spec never imports code (docs/own-controller.md)
        require(v)
        return v

    @field_validator("params", mode="before")
    @classmethod
    def _params(cls, v, info: ValidationInfo):
        """Every parameter of :data:`PARAMS` and the active effect magnitudes, their defaults
        filled in (a ramp ends where it starts: the altitude the same draw, Mach the spec's)."""
        if not isinstance(v, dict):
            return v
        effects = info.data.get("effects")
        active = active_effect_params({"effects": effects})
        for name in v:
            if name in EFFECT_PARAMS and name not in active:
                need = EFFECT_PARAMS[name][5]
                switch = SWITCH_TEXT.get(need, f"effects.{need} = true")
                raise BadInput(f"params.{name}", plain(v[name]), f"used only with {switch}")
        out = {name: v[name] if name in v else fixed_law(name, PARAMS[name][0])
               for name in PARAMS}
        for name in active:
            if name in v:
                out[name] = v[name]
            elif name == "altitude_end_m":
                out[name] = {"dist": "same_as", "param": "altitude_m"}
            elif name == "mach_end":
                out[name] = fixed_law(name, info.data.get("mach", MACH_0))
            else:
                out[name] = fixed_law(name, EFFECT_PARAMS[name][0])
        unknown = [k for k in v if k not in out]
        if unknown:  # every one at once (validate() joins them to the spec's other unknowns)
            raise UnknownKeys([(f"params.{k}", plain(v[k]), [*PARAMS, *active])
                               for k in unknown])
        return out

    @field_validator("commands")
    @classmethod
    def _segments(cls, v, info: ValidationInfo):
        steps = info.data.get("steps")
        if steps is None:
            return v
        field = "commands.segment_steps"
        n = {"fixed": lambda: len(v.values_N), "reachable-fraction": lambda: len(v.fractions),
             "reachable-uniform": lambda: v.n_commands}[v.rule]()
        seg = v.segment_steps
        if seg is None:
            if steps % n:
                raise BadInput(field, None, f"a list of {n} segment lengths summing to "
                               f"steps={steps} (steps is not divisible by {n})")
            return v.replace(segment_steps=[steps // n] * n)
        if len(seg) != n:
            raise BadInput(field, seg, f"a list of {n} integers >= 1 (one per command)")
        if sum(seg) != steps:
            raise BadInput(field, seg, f"integers >= 1 summing to steps={steps}")
        return v

    @field_validator("sweep", mode="before")
    @classmethod
    def _sweep(cls, v):
        if not isinstance(v, dict):
            return v
        if not v:
            raise BadInput("sweep", v, "a table param -> non-empty list of values")
        for name, vals in v.items():
            field = f"sweep.{name}"
            if name not in SWEEPABLE:
                raise BadInput(field, vals, "a sweep over one of " + ", ".join(SWEEPABLE))
            if isinstance(vals, list) and not vals:
                raise BadInput(field, vals, "a non-empty list of values")
        return v

    @field_validator("sweep")
    @classmethod
    def _sweep_range(cls, v):
        for name, vals in (v or {}).items():
            _, lo, hi, lo_open, unit = PARAMS[name]
            for i, x in enumerate(vals):
                if not (lo is None or (x > lo if lo_open else x >= lo)) or not (
                        hi is None or x <= hi):
                    raise BadInput(f"sweep.{name}[{i}]", x, interval(lo, hi, lo_open, unit))
        return v

    @model_validator(mode="wrap")
    @classmethod
    def _resolve(cls, raw, handler, info: ValidationInfo):
        """The rules across fields, once every field is valid: the defaults that depend on
        other fields (cases from a sweep or a design), a controller file's values, the
        command window, the controller options against the preset, the study designs, a
        user's table, and the inputs that would take no effect (docs/contracts.md §4.3)."""
        if isinstance(raw, ResolvedSpec):
            return raw
        if not isinstance(raw, dict):
            return handler(raw)
        given = raw  # what the user wrote (the designs read which keys were given)
        if "sweep" in raw and "cases" not in raw and isinstance(raw["sweep"], dict) and all(
                isinstance(x, list) for x in raw["sweep"].values()):
            raw = {**raw, "cases": sum(len(x) for x in raw["sweep"].values())}
        spec = handler(raw)
        if spec.controller.endswith(".toml"):
            _check_controller_file(spec)
        shortest = min(spec.commands.segment_steps)
        if spec.convergence.window > shortest:
            raise BadInput("convergence.window", spec.convergence.window,
                           f"[1, {shortest}] (the shortest command segment)")
        if spec.controller_options is not None:
            preset_config(spec.controller, spec.controller_options.as_dict())
        keys = ("design", "sampling", "qmc_replicates", "saltelli", "correlation")
        if any(k in given for k in keys):
            d = spec.as_dict()
            for k in keys:
                d.pop(k, None)
            resolve_designs(given, d)
            _set(spec, cases=d["cases"], **{k: d.get(k) for k in keys})
            if spec.correlation is not None and not isinstance(spec.correlation, Correlation):
                _set(spec, correlation=Correlation(**d["correlation"]))
        if spec.table is not None:
            _set(spec, table=_resolve_table(spec))
        if (info.context or {}).get("check_inert", True):
            _refuse_inert(spec)
        return spec

    # ---- derived values, computed here once

    @property
    def n_chunks(self) -> int:
        """Number of chunks of ``chunk`` cases (``chunk`` fixed: the runner's
        ``resolve_chunk``)."""
        return n_chunks(self)

    def chunk_case_ids(self, index: int) -> range:
        """Case ids of chunk ``index``."""
        return chunk_case_ids(self, index)

    @property
    def engine_columns(self) -> tuple[str, ...]:
        """The columns the engine's ``run_chunk`` reads (:func:`engine_columns`)."""
        return engine_columns(self)

    @property
    def active_effect_params(self) -> list[str]:
        """The effect magnitudes this spec samples (in :data:`EFFECT_PARAMS` order)."""
        return active_effect_params(self)

    @property
    def random_params(self) -> list[str]:
        """The parameters drawn at random, in sampling order."""
        return random_params(self)

    @property
    def laws(self) -> dict:
        """Each parameter's law as a frozen ``scipy.stats`` distribution (None: a constant)."""
        return {name: frozen(law.as_dict()) for name, law in self.params.items()
                if law.dist != "same_as"}

    @property
    def convergence_text(self) -> str:
        """The convergence definition in words (recorded with every result)."""
        return convergence_text(self)

def _check_controller_file(spec: ResolvedSpec) -> None:
    """A controller file's ``[params]`` (docs/tuning.md §4) are the spec's: each must be the
    spec's fixed value (``--controller FILE`` on the command line sets them), never silently
    dropped."""
    for name, value in read_controller_file(spec.controller, "controller")["params"].items():
        law = spec.params[name]
        if law != {"dist": "fixed", "value": value}:
            raise BadInput(f"params.{name}", law.get("value", law.get("dist")),
                           f"{value!r}, the value the controller file {spec.controller} "
                           "sets (--controller FILE on the command line applies it)")


def _resolve_table(spec: ResolvedSpec) -> str:
    """``table = "PATH"`` (docs/contracts.md §4.4): a user's equilibrium table file instead of
    the shipped one, recorded as its absolute path only where given (older specs keep their
    hash); its contents' hash goes to the manifest (resume refuses a changed table)."""
    path = spec.table
    if spec.equilibrium != "table":
        raise Inert("table", path, 'only with equilibrium = "table" (cantera uses no table)')
    p = Path(path).expanduser().resolve()
    if not p.is_file():
        raise BadInput("table", path, "an existing table file (sfrj table build --out FILE)")
    return str(p)


def preset_config(controller: str, options: dict | None):
    """The preset ``controller``'s config with the ``controller_options`` its config has as
    fields over it (the others are refused as inert); options that make an invalid config (e.g.
    ``dmac-incr-lag``'s 4 input lags with ``output_lags = 2`` exceed the Hewer gain's state size)
    raise BadInput naming the option. The spec's validation calls it so that they are refused
    before any work; ``campaigns.execution.engine.loop_config`` builds the loop's controller with
    it."""
    ccfg = PRESETS[controller]
    names = {f.name for f in dataclasses.fields(ccfg)}
    options = {k: v for k, v in (options or {}).items() if k in names}
    if not options:
        return ccfg
    try:
        return dataclasses.replace(ccfg, **options)
    except ValueError as exc:  # e.g. the preset's lags with the spec's (docs/controller.md §13.4)
        key = next((k for k in ("input_lags", "output_lags", "gain") if k in options),
                   next(iter(options)))
        raise BadInput(f"controller_options.{key}", options[key],
                       f"a value the {controller} preset accepts: {exc}") from None


def _refuse_inert(spec: ResolvedSpec) -> None:
    found = inert_inputs(spec)
    if found:
        field, value, needs = found[0]
        raise Inert(field, plain(value), f"only with {needs}")


# ----------------------------------------------------------------------------- inert inputs
# (docs/contracts.md §4.3: an input that would take no effect in its context is refused)


def _from_design(spec: dict, name: str) -> bool:
    """Whether an explicit design's column gives parameter ``name`` (its law is then unused)."""
    return name in ((spec.get("design") or {}).get("columns") or ())


def _flat_ramp(spec: dict) -> bool:
    """Whether a resolved ``trajectory = "ramp"`` ends where it starts in every case: the end
    altitude the start's own draw (``same_as``) or the same fixed value, and the end Mach the
    spec's ``mach`` (a ramp with both ends equal is the constant flight)."""
    p = spec["params"]
    if any(_from_design(spec, k) for k in ("altitude_m", "altitude_end_m", "mach_end")):
        return False
    h0, h1 = p["altitude_m"], p["altitude_end_m"]
    same_h = h1.get("dist") == "same_as" or (h0["dist"] == "fixed"
                                              and support_is(h1, h0["value"]))
    return same_h and support_is(p["mach_end"], float(spec["mach"]))


def inert_inputs(spec: dict, given=()) -> list[tuple[str, object, str]]:
    """The inputs of a resolved campaign spec (not a grid: one of its cells) that would take
    no effect in its context (docs/contracts.md §4.3), as ``(field, value, what it needs)``;
    :func:`resolve` refuses the first (a grid: the first that no cell uses).

    A value at its default changes nothing and is not listed, unless its field is in ``given``
    (a grid's axes: set in every cell); an option the controller's config does not have is
    listed whatever its value. The context is the controller (its config's fields,
    ``case_params``, ``uses_bounds``, ``follows_bounds()``) and the effect switches."""
    out: list[tuple[str, object, str]] = []
    given = set(given)

    def changed(field: str, value, default) -> bool:
        return field in given or value != default

    name = spec["controller"]
    ccfg = PRESETS[name]
    reads = type(ccfg).case_params
    for key in CONTROLLER_PARAMS:
        if key not in reads and changed(f"params.{key}", spec["params"][key],
                                        fixed_law(key, PARAMS[key][0])):
            out.append((f"params.{key}", spec["params"][key],
                        f"{NEEDS[f'params.{key}']}; controller = {name!r} does not"))
    for key, vals in (spec.get("sweep") or {}).items():
        if key not in reads:
            out.append((f"sweep.{key}", vals,
                        f"{NEEDS[f'params.{key}']}; controller = {name!r} does not"))
    names = {f.name for f in dataclasses.fields(ccfg)}
    for key, value in (spec.get("controller_options") or {}).items():
        if key not in names:
            out.append((f"controller_options.{key}", value,
                        f"{NEEDS[f'controller_options.{key}']}; controller = {name!r} has no "
                        f"{key}"))
    if "noise_variance" in (spec.get("controller_options") or {}) and support_is(
            spec["params"]["sigma_v"], 0.0) and not _from_design(spec, "sigma_v") and not any(
            (spec.get("sweep") or {}).get("sigma_v") or ()):
        # u + 0 either way: the reading of sigma_v matters only where there is excitation
        out.append(("controller_options.noise_variance",
                    spec["controller_options"]["noise_variance"],
                    "params.sigma_v > 0 (or a sweep over it): with sigma_v = 0 there is no "
                    "excitation to read as a variance or a standard deviation"))
    e = spec.get("effects")
    if not e:
        return out
    flat = e["trajectory"] == "ramp" and _flat_ramp(spec)
    if flat:
        out.append(("effects.trajectory", "ramp",
                    "params.altitude_end_m or params.mach_end other than the ramp's start "
                    "(params.altitude_m, mach): a ramp that ends where it starts is the "
                    "constant flight"))
    if e["trajectory"] == "table" and spec["commands"]["rule"] != "reachable-uniform":
        # the table sets the altitude and Mach of every step (campaigns.engine.profiles)
        for field, value, default in (
                ("params.altitude_m", spec["params"]["altitude_m"],
                 fixed_law("altitude_m", PARAMS["altitude_m"][0])),
                ("mach", spec["mach"], ResolvedSpec.model_fields["mach"].default)):
            if changed(field, value, default):
                out.append((field, value, 'effects.trajectory = "constant" or "ramp", or '
                            'commands.rule = "reachable-uniform" (the trajectory table sets '
                            "the altitude and Mach of every step)"))
    moving = e["trajectory"] != "constant" and not flat
    for key, switch, needs in (
            ("actuator_delay_steps", e["actuator"], NEEDS["effects.actuator_delay_steps"]),
            ("sensor_delay_steps", e["sensors"], NEEDS["effects.sensor_delay_steps"]),
            ("knots", moving, NEEDS["effects.knots"]),
            ("bounds", moving, NEEDS["effects.knots"])):  # the trajectory part of its needs
        if changed(f"effects.{key}", e[key], EFFECT_DEFAULTS[key]) and not switch:
            out.append((f"effects.{key}", e[key], needs))
    if (moving and changed("effects.bounds", e["bounds"], EFFECT_DEFAULTS["bounds"])
            and not ccfg.follows_bounds()):
        out.append(("effects.bounds", e["bounds"],
                    "a controller whose normalization follows the envelope "
                    f"({presets_where(lambda c: c.follows_bounds())}); controller = {name!r} "
                    + ("keeps its scaling frozen at step 0 (follow_scaling = false)"
                       if ccfg.uses_bounds else "does not normalize by the bounds")))
    if (changed("effects.bounds_model", e.get("bounds_model", "nominal"), "nominal")
            and not ccfg.uses_bounds):
        out.append(("effects.bounds_model", e["bounds_model"],
                    f"{NEEDS['effects.bounds_model']}; controller = {name!r} does not"))
    for i, fault in enumerate(e["faults"]):
        if fault in ("effectiveness", "stuck") and not e["actuator"]:
            # the plant takes r_0 from u without the actuator (sfrj/loop.py _plant_solve): the
            # fault would never reach the cowl
            out.append((f"effects.faults[{i}]", fault, "effects.actuator = true (the fault acts "
                        "on the actuator's cowl)"))
    ideal = {"tau_a_s": 0.0, "rate_mm_s": EFFECT_PARAMS["rate_mm_s"][0], "k_e": 1.0}
    if e["actuator"] and not set(e["faults"]) & {"effectiveness", "stuck"} and \
            e["actuator_delay_steps"] == 0 and all(
                support_is(spec["params"][k], x) and not _from_design(spec, k)
                for k, x in ideal.items()):
        # the ideal actuator: r_0 = u exactly (sfrj/physics/effects.py actuate), the run is the
        # one without it, bit for bit (tests/test_inert_inputs.py runs it)
        out.append(("effects.actuator", True, NEEDS["effects.actuator"]))
    quiet = ("noise_p_t4", "noise_X_CO", "noise_thrust", "tau_p_t4_s", "tau_X_CO_s",
             "tau_thrust_s")
    if e["sensors"] and not any(e["sensor_delay_steps"]) and all(
            support_is(spec["params"][k], 0.0) and not _from_design(spec, k) for k in quiet):
        # ideal sensors: the measurement is the plant's output (docs/dynamics.md §3)
        out.append(("effects.sensors", True, NEEDS["effects.sensors"]))
    if e.get("bounds_model") == "model" and ccfg.uses_bounds and all(
            support_is(spec["params"][k], EFFECT_PARAMS[k][0]) and not _from_design(spec, k)
            for k in ("model_alpha", "model_eta_c")):
        out.append(("effects.bounds_model", "model",
                    "params.model_alpha or params.model_eta_c other than the nominal values "
                    "(the model at its defaults is the nominal model: bounds_model = "
                    '"nominal")'))
    for i, fault in enumerate(e["faults"]):
        param, identity = {"effectiveness": ("fault_ke", 1.0),
                           "throat": ("fault_throat", 0.0)}.get(fault, (None, None))
        if param and support_is(spec["params"][param], identity) and \
                not _from_design(spec, param):
            out.append((f"effects.faults[{i}]", fault,
                        f"params.{param} other than {identity:g} (a law whose support is not "
                        f"just {{{identity:g}}}: at {identity:g} the fault changes nothing)"))
    if e["faults"]:
        last = int(spec["steps"]) - 1
        hi = support_max(spec["params"]["fault_step"])
        if not hi <= last:
            out.append(("params.fault_step", spec["params"]["fault_step"],
                        f"a step <= steps - 1 = {last} over the law's whole support (a fault at "
                        "or after the last step never happens)"))
    return out


# ----------------------------------------------------------------------------- grids

#: case-table columns an axis name may not take (the grid's own and the engine's identifiers)
_GRID_RESERVED = {"case_id", "seed", "cell", "draw", "status", "converged", "feasible"}


def _flatten_grid(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten_grid(value, path + "."))
        else:
            out[path] = value
    return out


def grid_axis_name(key: str) -> str:
    """The case-table column of a grid axis: the parameter's own column for ``params.NAME``
    (its value is the cell's), else the dotted key with ``_`` for ``.`` (``controller``,
    ``effects_actuator``, ``controller_options_gain``)."""
    return key[len("params."):] if key.startswith("params.") else key.replace(".", "_")


def _drop_inactive_effect_params(raw: dict, set_by_axes=()) -> dict:
    """A cell that switches an effect off keeps no magnitudes of it from the base (they would be
    refused); a magnitude an axis sets stays (and is refused: the axis is wrong)."""
    params = raw.get("params")
    if not isinstance(params, dict):
        return raw
    try:
        needs = effect_needs(Effects.model_validate(raw["effects"])) if "effects" in raw else set()
    except (BadInput, ValidationError):
        return raw  # resolve() reports it
    keep = {k: v for k, v in params.items()
            if k not in EFFECT_PARAMS or EFFECT_PARAMS[k][5] in needs
            or f"params.{k}" in set_by_axes}
    return {**raw, "params": keep}


def _base_of(raw: dict) -> dict:
    """The spec without its grid (what every cell overrides)."""
    return {k: copy.deepcopy(v) for k, v in raw.items() if k not in ("grid", "cases")}


def cell_raw(base: dict, axes, cell: int, draws: int) -> dict:
    """The raw spec of grid cell ``cell`` (C order over ``axes``, the last fastest): ``base``
    with each axis's value set and ``cases = draws`` (the same cell run as its own campaign)."""
    overrides = {"cases": draws}
    for axis, j in zip(axes, _cell_index(axes, cell), strict=True):
        overrides[axis["key"]] = axis["values"][j]
    return _drop_inactive_effect_params(apply_overrides(base, overrides),
                                        {a["key"] for a in axes})


def _cell_index(axes, cell: int) -> tuple[int, ...]:
    import numpy as np

    return tuple(int(i) for i in np.unravel_index(cell, [len(a["values"]) for a in axes]))


def n_cells(spec: dict) -> int:
    """Cells of a resolved grid spec (1 without a grid)."""
    g = spec.get("grid")
    return math.prod(len(a["values"]) for a in g["axes"]) if g else 1


def resolve_grid(raw: dict, resolve) -> ResolvedSpec:
    """A spec with ``[grid]``: the spec without it resolved as the campaign's base (it must be
    valid alone), every cell resolved as its own campaign (``cell_raw``: bad values name
    ``grid.KEY[i]``), ``cases`` = cells x draws; ``resolve``: the resolver of a raw spec
    (campaigns.specs.spec.resolve: overrides, and grids within)."""
    grid = raw["grid"]
    if not isinstance(grid, dict):
        raise BadInput("grid", grid, "a table")
    if isinstance(grid.get("axes"), list):  # a resolved spec's grid (resume re-resolves it)
        flat = {"draws": grid.get("draws")}
        flat.update({a["key"]: a["values"] for a in grid["axes"] if isinstance(a, dict)})
    else:
        flat = _flatten_grid(grid)
    if "draws" not in flat:
        raise BadInput("grid.draws", None, "an integer >= 1 (random draws per cell)")
    draws = flat.pop("draws")
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise BadInput("grid.draws", draws, "an integer >= 1 (random draws per cell)")
    if not flat:
        raise BadInput("grid", grid, "at least one axis KEY = [values] besides draws")
    if "sweep" in raw:
        raise BadInput("grid", "<table>", "a spec with either [grid] or [sweep], not both")
    for key, why in (("stopping", "a grid runs every cell to grid.draws (stopping would end "
                                  "inside a cell)"),
                     ("design", "a grid draws its cells' inputs (an explicit design is one "
                                "campaign's rows)")):
        if key in raw:
            raise BadInput(key, "<given>", f"absent in a spec with [grid]: {why}")
    axes, names = [], {}
    for key, values in flat.items():
        field = f"grid.{key}"
        if key not in GRID_KEYS and not key.startswith(GRID_PREFIXES):
            raise BadInput(field, values, "an axis over " + ", ".join(GRID_KEYS) + " or a key "
                           "under " + ", ".join(p + "*" for p in GRID_PREFIXES))
        if not isinstance(values, list):
            raise BadInput(field, values, "a list of values")
        if not values:
            raise BadInput(field, values, "a non-empty list of values")
        for i, v in enumerate(values):
            if isinstance(v, dict | list) or isinstance(v, float) and not math.isfinite(v):
                raise BadInput(f"{field}[{i}]", v, "a number, string or boolean")
        if len({json.dumps(v) for v in values}) != len(values):
            raise BadInput(field, values, "distinct values (each is a cell coordinate)")
        name = grid_axis_name(key)
        if name in _GRID_RESERVED or name in names:
            raise BadInput(field, values, f"an axis whose column {name!r} is not taken"
                           + (f" (by grid.{names[name]})" if name in names else ""))
        names[name] = key
        axes.append({"key": key, "name": name, "values": list(values)})
    cells = math.prod(len(a["values"]) for a in axes)
    if "cases" in raw and raw["cases"] != cells * draws:
        raise BadInput("cases", raw["cases"], f"{cells * draws} (cells x grid.draws = {cells} x "
                       f"{draws}) or absent")
    base = _base_of(raw)
    inert = None  # the inputs no cell uses so far: (field, value, needs), by field
    for cell in range(cells):  # every cell must be a valid campaign: refused before anything runs
        idx = _cell_index(axes, cell)
        try:
            cell_spec_ = resolve(cell_raw(base, axes, cell, draws), check_inert=False)
            found = {f: (f, v, n) for f, v, n in
                     inert_inputs(cell_spec_, given=[a["key"] for a in axes])}
            inert = found if inert is None else {f: inert[f] for f in inert if f in found}
            if not inert:
                continue
            if cell == cells - 1:
                field, value, needs = next(iter(inert.values()))
                raise Inert(field, value, f"only with {needs} (in no cell of the grid)")
        except BadInput as exc:
            for axis, j in zip(axes, idx, strict=True):
                if exc.field == axis["key"] or exc.field.startswith(axis["key"] + "."):
                    raise type(exc)(f"grid.{axis['key']}[{j}]", axis["values"][j],
                                    exc.allowed) from None
            raise
    spec = resolve({**base, "cases": cells * draws}, check_inert=False)
    return spec.replace(grid=Grid(axes=[Axis(**a) for a in axes], draws=draws))


# ----------------------------------------------------------------------------- errors


def _dotted(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


_RULE_MODELS = {"fixed": CommandsFixed, "reachable-uniform": CommandsUniform,
                "reachable-fraction": CommandsFraction}


def _submodels(ann) -> list:
    import typing

    out = []
    for a in (ann, *typing.get_args(ann)):
        if isinstance(a, type) and issubclass(a, BaseModel):
            out.append(a)
    return out


def _walk(loc: tuple):
    """``(field path without union tags, FieldInfo or None, annotation, model of the table)``
    of an error's location (``('commands', 'fixed', 'values_N', 0)``)."""
    import typing

    model: Any = ResolvedSpec
    path, fi, ann, table = [], None, None, ResolvedSpec
    i = 0
    while i < len(loc):
        part = loc[i]
        if isinstance(part, int):
            path.append(part)
            ann = _item_type(ann)
            fi = None if fi is None else _ItemOf(fi)
            i += 1
            continue
        fields = getattr(model, "model_fields", {})
        if part not in fields:
            table_of = _unwrap(ann)
            if model is None and typing.get_origin(table_of) is dict:
                path.append(part)  # a key of a table field (sweep.lam): then its value's type
                ann = typing.get_args(table_of)[1] if typing.get_args(table_of) else None
            elif model is None and typing.get_origin(ann) in (Union, types.UnionType):
                pass  # a plain union's member name ('str', 'constrained-int'): not a key
            else:
                path.append(part)
            i += 1
            continue
        path.append(part)
        fi = fields[part]
        ann = fi.annotation
        table = model
        nxt = loc[i + 1] if i + 1 < len(loc) else None
        if model is ResolvedSpec and part == "commands" and nxt in _RULE_MODELS:
            model = _RULE_MODELS[nxt]
            i += 2
            continue
        if model is Params and isinstance(nxt, str) and (nxt == "number" or nxt in LAWS[part]):
            model = None if nxt == "number" else LAWS[part][nxt]
            i += 2
            continue
        subs = _submodels(ann)
        model = subs[0] if subs else None
        i += 1
    return tuple(path), fi, ann, table


def _unwrap(ann):
    """An annotation without ``| None`` and ``Annotated[...]`` (``Annotated[int, ...] | None``
    -> ``int``; ``list[X] | None`` -> ``list[X]``)."""
    import typing

    while True:
        if typing.get_origin(ann) in (Union, types.UnionType):
            rest = [a for a in typing.get_args(ann) if a is not type(None)]
            if len(rest) != 1:
                return ann
            ann = rest[0]
        elif typing.get_origin(ann) is Annotated:
            ann = typing.get_args(ann)[0]
        else:
            return ann


def _item_type(ann):
    """The item type of a list annotation (``list[X]``, or ``list[X] | None``), else None."""
    import typing

    args = typing.get_args(_unwrap(ann))
    return args[0] if args else None


class _ItemOf:
    """A list item's field: the list's unit and description, none of its own constraints."""

    def __init__(self, fi):
        self.json_schema_extra = fi.json_schema_extra
        self.metadata = []


def _bounds(*sources) -> dict:
    """The gt/ge/lt/le constraints in field metadata (pydantic and annotated-types objects)."""
    import typing

    out = {}
    todo = list(sources)
    while todo:
        x = todo.pop()
        if x is None:
            continue
        if typing.get_origin(x) is Annotated:
            todo.extend(typing.get_args(x))
            continue
        if typing.get_origin(x) in (Union, types.UnionType):
            todo.extend(a for a in typing.get_args(x) if a is not type(None))
            continue
        for k in ("gt", "ge", "lt", "le"):
            v = getattr(x, k, None)
            if v is not None and not callable(v):
                out[k] = v
        todo.extend(getattr(x, "metadata", None) or [])
    return out


def _range_text(b: dict, integer: bool, unit: str = "") -> str:
    lo = b.get("gt", b.get("ge"))
    hi = b.get("lt", b.get("le"))
    if integer and hi is None:
        return f"an integer >= {lo + 1 if 'gt' in b else lo}" if lo is not None else type_name(int)
    if hi is None and lo is not None:  # a one-sided range reads as a bound
        return f"a number {'>' if 'gt' in b else '>='} {lo:g}" + (f" [{unit}]" if unit else "")
    left = "(" if "gt" in b or lo is None else "["
    right = ")" if "lt" in b or hi is None else "]"
    text = (f"{left}{'-inf' if lo is None else f'{lo:g}'}, "
            f"{'inf' if hi is None else f'{hi:g}'}{right}")
    return ("an integer in " if integer else "") + text + (f" {unit}" if unit else "")


def _allowed(err: dict, loc: tuple) -> str:
    """What a field allows, in the words of the errors' contract (docs/contracts.md §4)."""
    import typing

    kind, ctx = err["type"], err.get("ctx") or {}
    path, fi, ann, table = _walk(loc)
    extra = (fi.json_schema_extra if fi is not None and isinstance(fi.json_schema_extra, dict)
             else {})
    unit = extra.get("unit", "")
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        if path[:1] == ("params",) and len(path) >= 2 and path[-1] == "sigma":
            return "[0, inf)"
        if path[:1] == ("params",) and len(path) >= 3 and (path[-1] in ("a", "b")
                                                           or "weights" in path):
            return "(0, inf)"
        if path[:1] == ("params",) and len(path) >= 2 and path[-1] != "std" and \
                path[-1] != "group":
            name = path[1]
            _, lo, hi, lo_open, unit = (PARAMS[name] if name in PARAMS
                                        else EFFECT_PARAMS[name][:5])
            return interval(lo, hi, lo_open, unit)
        if path[-1] == "std":
            return "[0, inf)"
        b = _bounds(fi, ann) or {k: ctx[k] for k in ("gt", "ge", "lt", "le") if k in ctx}
        integer = _unwrap(ann) is int
        return _range_text(b, integer, unit)
    if kind == "law_dist":
        return "one of " + ", ".join(DISTS)
    if kind == "rule":
        return "one of " + ", ".join(RULES)
    if kind == "extra_forbidden":
        return "one of the keys " + ", ".join(sorted(_keys_at(loc[:-1])))
    if kind == "literal_error":
        if path == ("format",):
            return f"{SPEC_FORMAT} (the spec format this code reads)"
        choices = [a for t in (ann, *typing.get_args(ann)) if typing.get_origin(t) is Literal
                   for a in typing.get_args(t)]
        return "one of " + ", ".join(map(str, choices)) if choices else err["msg"]
    if kind == "missing":
        law = err.get("input")
        if path[:1] == ("params",) and isinstance(law, dict):
            return f"a number (required by dist={law.get('dist', 'fixed')!r})"
        return "a value (required)"
    if kind in ("too_short", "too_long"):
        meta = fi.metadata if fi is not None else []
        n_min = next((getattr(x, "min_length", None) for x in meta if
                      getattr(x, "min_length", None) is not None), ctx.get("min_length"))
        n_max = next((getattr(x, "max_length", None) for x in meta if
                      getattr(x, "max_length", None) is not None), ctx.get("max_length"))
        if n_min is not None and n_min == n_max:
            return f"a list of {n_min} entries" + (f" [{unit}]" if unit else "")
        return "a non-empty list" if n_min == 1 else f"a list of at least {n_min} entries"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return type_name(int)
    if kind in ("float_type", "float_parsing"):
        return type_name(float)
    if kind == "finite_number":
        return "a finite number"
    if kind in ("bool_type", "bool_parsing"):
        return type_name(bool)
    if kind == "string_type":
        return type_name(str)
    if kind in ("dict_type", "model_type", "model_attributes_type"):
        return type_name(dict)
    if kind in ("list_type", "tuple_type"):
        return type_name(list)
    if kind == "string_pattern_mismatch":
        return {("name",): "a non-empty name without '/'"}.get(path, "a matching string")
    return err["msg"]


def _keys_at(loc: tuple) -> list[str]:
    """The keys the table at ``loc`` declares (an unknown key's message)."""
    path, fi, ann, table = _walk(loc + ("?",))
    if loc and loc[-1] in _RULE_MODELS and loc[:-1] == ("commands",):
        return list(_RULE_MODELS[loc[-1]].model_fields)
    if len(loc) >= 3 and loc[0] == "params" and loc[2] in LAWS.get(loc[1], {}):
        return list(LAWS[loc[1]][loc[2]].model_fields)
    if fi is None and table is not None:
        return list(table.model_fields)
    subs = _submodels(ann) if ann is not None else []
    return list(subs[0].model_fields) if subs else list(getattr(table, "model_fields", {}))


def _input(err: dict):
    v = err.get("input")
    if err["type"] == "law_dist" and isinstance(v, dict):
        return v.get("dist")
    if err["type"] == "missing":
        return None
    return plain(v) if isinstance(v, Node | dict | list) else v


def validate(raw: dict, *, check_inert: bool = True) -> ResolvedSpec:
    """The resolved spec of a raw spec (dotted overrides already applied); BadInput naming the
    first offending field (module docstring), or, where the errors include unknown keys, one
    :class:`~campaigns.core.errors.UnknownKeys` naming every unknown key at once (each with its
    closest allowed key)."""
    try:
        return ResolvedSpec.model_validate(raw, context={"check_inert": check_inert})
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        unknown = _unknown_keys(errors)
        if unknown:
            raise UnknownKeys(unknown) from None
        err = errors[0]
        inner = (err.get("ctx") or {}).get("error")
        if isinstance(inner, BadInput):
            raise inner from None
        loc = tuple(err["loc"])
        path = _walk(loc)[0]
        if err["type"] == "law_dist":
            path = (*path, "dist")
        elif err["type"] == "rule":
            path = ("commands", "rule")
        raise BadInput(_dotted(path), _input(err), _allowed(err, loc)) from None


def _unknown_keys(errors: list) -> list[tuple[str, Any, list[str]]]:
    """The unknown keys among pydantic's ``errors`` (``extra_forbidden``, and the validators'
    own :class:`~campaigns.core.errors.UnknownKeys`): (dotted key, value, the keys its table
    allows), in the order of the errors, each key once."""
    out: dict[str, tuple] = {}
    for err in errors:
        inner = (err.get("ctx") or {}).get("error")
        if isinstance(inner, UnknownKeys):
            for k, v, allowed in inner.keys:
                out.setdefault(k, (k, v, allowed))
        elif err["type"] == "extra_forbidden":
            loc = tuple(err["loc"])
            key = _dotted(_walk(loc)[0])
            out.setdefault(key, (key, _input(err), _keys_at(loc[:-1])))
    return list(out.values())
