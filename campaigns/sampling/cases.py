"""Per-case inputs of a campaign, each case's randomness from (campaign seed, case id) alone.

Every sampled quantity of case ``i`` draws from its own generator
``default_rng(SeedSequence([seed, i, stream]))``, where ``stream`` is a fixed number per quantity
(:data:`STREAMS`). So a case's inputs depend neither on the chunk it falls in, nor on the backend,
nor on where a resume happened, nor on which *other* parameters are random.
(The engine derives the excitation-noise key from (seed, case id) itself.)

A distribution with ``group = G`` is drawn per group of ``G`` consecutive case ids instead: case
``i`` takes the draw of ``SeedSequence([seed, i // G, stream])``, shared by its group (with
``G = 1`` that is the per-case stream above). The paper's MC2 uses it for the altitude: five
cases (five commands, each from its own case stream) per altitude draw.

A spec with ``sampling``, ``[correlation]`` or ``design`` (docs/studies.md §2-§3) takes the values
its study design fixes (:func:`campaigns.sampling.designs.design_values`); the range check of the draws
applies to them alike.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import pandas as pd

from ..core import BadInput, in_range, interval
from ..specs import (
    EFFECT_PARAMS,
    ENGINE_COLUMNS,
    PARAMS,
    active_effect_params,
    frozen,
    sweep_points,
)
from ..specs.designs import SPEC_KEYS
from .designs import REPLICATE_COLUMN, design_values, replicate_of
from .laws import STREAMS, case_rng, constant_value, direct_draw


def _stream_draws(spec: dict, name: str, dist: dict, case_ids: np.ndarray) -> np.ndarray | None:
    """Draws of ``name`` from the case streams (None for a constant law)."""
    draw = direct_draw(dist)
    if draw is None:
        law = frozen(dist)
        if law is None:
            return None
        draw = lambda rng: law.rvs(random_state=rng)  # noqa: E731
    group = int(dist.get("group", 1))
    draws: dict[int, float] = {}  # one draw per stream id (a group's cases share it)
    for c in case_ids:
        j = int(c) // group
        if j not in draws:
            draws[j] = draw(case_rng(spec["seed"], j, STREAMS[name]))
    return np.array([draws[int(c) // group] for c in case_ids], dtype=float)


def draw_param(spec: dict, name: str, case_ids: Iterable[int]) -> np.ndarray:
    """Draws of parameter ``name`` for ``case_ids`` [its unit]; raises BadInput when a normal
    or lognormal draw (the unbounded laws) falls outside the parameter's physical range (use
    truncnorm, beta or triangular then)."""
    case_ids = np.asarray(list(case_ids), dtype=np.int64)
    dist = spec["params"][name]
    if dist["dist"] == "same_as":  # e.g. a ramp's end altitude defaults to its start's draw
        return draw_param(spec, dist["param"], case_ids)
    out = None
    if not SPEC_KEYS.isdisjoint(spec):  # a study design (campaigns.specs.designs) may fix them
        out = design_values(spec, name, case_ids)
    if out is None:
        out = _stream_draws(spec, name, dist, case_ids)
        if out is None:
            return np.full(case_ids.shape, float(constant_value(dist)))
    _, lo, hi, lo_open, unit = PARAMS[name] if name in PARAMS else EFFECT_PARAMS[name][:5]
    bad = ~in_range(out, lo, hi, lo_open)
    if bad.any():
        i = int(np.argmax(bad))
        raise BadInput(f"params.{name}", f"draw {out[i]:.6g} for case {case_ids[i]}",
                       f"draws inside {interval(lo, hi, lo_open, unit)}"
                       f" (bound the law with dist = \"truncnorm\")")
    return out


#: case ids per block of the up-front draw check (the ids are never materialised whole)
CHECK_BLOCK = 100_000


def check_draws(spec: dict) -> None:
    """Up-front check that every draw of every unbounded (normal, lognormal) law stays in
    range, in blocks of :data:`CHECK_BLOCK` case ids (memory bounded for any case count)."""
    for name, dist in spec["params"].items():
        if (dist["dist"] == "normal" and dist["std"] > 0) or (
                dist["dist"] == "lognormal" and dist["sigma"] > 0):
            for start in range(0, spec["cases"], CHECK_BLOCK):
                draw_param(spec, name, range(start, min(start + CHECK_BLOCK, spec["cases"])))


def reachable_commands(spec: dict, case_ids, altitude_m: np.ndarray,
                       reachable: Callable) -> list[list[float]]:
    """The ``reachable-uniform`` rule: ``n_commands`` uniform draws per case in the reachable
    range ``[a, b]`` at its altitude less the margin ``m`` at each end [N]: ``[a + m (b - a),
    b - m (b - a)]`` (``margin_mode = "width"``) or ``[(1 + m) a, (1 - m) b]`` (``"relative"``).

    ``reachable(altitude_m, mach=..., equilibrium=...) -> (thrust_min_N, thrust_max_N)``.
    """
    cmd = spec["commands"]
    lo, hi = reachable(np.asarray(altitude_m, float), mach=spec["mach"],
                       equilibrium=spec["equilibrium"])
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = cmd["margin"]
    case_ids = [int(c) for c in case_ids]
    relative = cmd.get("margin_mode", "width") == "relative"
    if relative:
        lo_r, hi_r = (1.0 + m) * lo, (1.0 - m) * hi
        if np.any(lo_r > hi_r):
            i = int(np.argmax(lo_r > hi_r))
            raise BadInput("commands.margin", m, f"a margin that leaves a non-empty range "
                           f"(case {case_ids[i]}: [{lo_r[i]:.4g}, {hi_r[i]:.4g}] N)")
    out = []
    for i, c in enumerate(case_ids):
        u = case_rng(spec["seed"], c, STREAMS["commands"]).uniform(size=cmd["n_commands"])
        if relative:
            out.append([float(lo_r[i] + (hi_r[i] - lo_r[i]) * x) for x in u])
        else:  # the width reading, written exactly as before margin_mode existed
            a, b = lo[i], hi[i]
            out.append([float(a + (b - a) * (m + (1.0 - 2.0 * m) * x)) for x in u])
    return out


def sample_cases(spec: dict, case_ids: Iterable[int], reachable: Callable | None = None
                 ) -> pd.DataFrame:
    """The input rows of ``case_ids``: :data:`ENGINE_COLUMNS`, plus ``varied`` and
    ``varied_value`` for a sweep.

    Parameters
    ----------
    spec : dict
        A resolved spec (:func:`campaigns.specs.spec.resolve`).
    case_ids : iterable of int
        Case ids (0 <= id < spec["cases"]).
    reachable : callable, optional
        ``engine.reachable_range``; needed by the ``reachable-uniform`` command rule only.
    """
    ids = np.asarray(list(case_ids), dtype=np.int64)
    cols: dict = {"case_id": ids, "seed": np.full(ids.shape, spec["seed"], dtype=np.int64)}
    for name in PARAMS:
        cols[name] = draw_param(spec, name, ids)
    for name in active_effect_params(spec):
        cols[name] = draw_param(spec, name, ids)
    if spec.get("sampling") in ("sobol", "lhs"):  # the replicate of each case (its interval)
        cols[REPLICATE_COLUMN] = replicate_of(spec, ids)
    if "fault_step" in cols:
        cols["fault_step"] = np.floor(cols["fault_step"])  # a step: drawn, then floored
    points = sweep_points(spec)
    if points:
        which = [points[int(c) % len(points)] for c in ids]
        cols["varied"] = [p for p, _ in which]
        cols["varied_value"] = np.array([v for _, v in which], float)
        for j, (p, v) in enumerate(which):
            cols[p][j] = v
    cmd = spec["commands"]
    if cmd["rule"] == "fixed":
        commands = [list(cmd["values_N"]) for _ in ids]
    elif cmd["rule"] == "reachable-fraction":
        # the commands follow the reachable range along the run: the engine computes them
        # (and records commands_N, the command at each segment's start)
        commands = [[float("nan")] * len(cmd["fractions"]) for _ in ids]
        cols["command_fractions"] = [list(cmd["fractions"]) for _ in ids]
    else:
        if reachable is None:
            raise ValueError("the reachable-uniform rule needs engine.reachable_range")
        commands = reachable_commands(spec, ids, cols["altitude_m"], reachable)
    cols["commands_N"] = commands
    cols["segment_steps"] = [list(cmd["segment_steps"]) for _ in ids]
    cols["controller"] = [spec["controller"]] * len(ids)
    df = pd.DataFrame(cols)
    order = list(ENGINE_COLUMNS) + [c for c in df.columns if c not in ENGINE_COLUMNS]
    return df[order]
