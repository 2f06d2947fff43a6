"""The adaptation study (issue "Where adaptation pays"): for each plant effect, its magnitude
swept from none until the controllers fail, x every controller x common random draws of
(alpha, eta_c), as one grid campaign per effect (docs/studies.md §8).

:data:`EFFECTS` holds each sweep as data: the spec it starts from (the MC1 draws, a 100 N step
at 30 km, the effect switched on) and the swept magnitude (a grid axis). :func:`run_study` runs
(or continues: each effect is a resumable campaign under ``OUT/<effect>``) every sweep and writes
``OUT/summary.json``, ``OUT/thresholds.csv`` (per effect and controller: the largest magnitude up
to which the rate stays at or above 95 %, walking up from the first value; the two-sided range
held around the nominal value; the rates with their 95 % Wilson intervals at the threshold and
at the first failing value, :data:`THRESHOLD_COLUMNS`) and one figure per
effect (``OUT/figures/<effect>.png``: rate with 95 % Wilson bands against the magnitude, a line
per controller). Rates are over the feasible cases (the command reachable by that draw's plant
throughout the run, with the effect: ``feasible``); the rate over all cases is kept too.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

from .. import api
from ..core.atomic import atomic_write_figure, atomic_write_text
from ..core.errors import BadInput, Inert
from ..model import jaxcache
from ..model.controllers import known
from ..results.analysis import summarize_by
from ..results.figures import pyplot
from ..specs import CONTROLLERS
from ..specs.spec import resolve

#: the MC1 draws and the nominal 100 N step at 30 km every sweep starts from
_BASE = {
    "steps": 1000, "histories": "none",
    "params": {"alpha": {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8},
               "eta_c": {"dist": "normal", "mean": 0.75, "std": 0.05}},
    "commands": {"rule": "fixed", "values_N": [100.0]},
}

def _ramp(what: str, start_m: float, ends_m: list[float], frozen: bool = False) -> dict:
    """A trajectory sweep: a ramp from ``start_m`` to each end altitude over the run, the command
    at 40 % of the reachable range along it, the normalization bounds following the flight
    condition or (``frozen``) those of step 0."""
    effects = {"trajectory": "ramp", **({"bounds": "frozen"} if frozen else {})}
    return {"what": what,
            "spec": {"effects": effects, "params": {"altitude_m": start_m},
                     "commands": {"rule": "reachable-fraction", "fractions": [0.4]}},
            "key": "params.altitude_end_m", "values": list(ends_m), "unit": "m"}


#: effect -> (description, spec overrides over _BASE, swept key, values, unit, and the value
#: without the effect, ``nominal``: the first value unless given), each curve starting at the
#: weakest (or absent) effect
EFFECTS: dict[str, dict] = {
    "actuator-lag": {
        "what": "cowl actuator time constant tau_a (first-order lag, no rate limit)",
        "spec": {"effects": {"actuator": True}},
        "key": "params.tau_a_s", "values": [0.0, 0.05, 0.1, 0.2, 0.3, 0.4], "unit": "s"},
    "effectiveness": {
        "what": "cowl effectiveness k_e (unknown gain of the actuator)",
        "spec": {"effects": {"actuator": True}},
        "key": "params.k_e", "values": [0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0], "unit": "",
        "nominal": 1.0},
    "actuator-delay": {
        "what": "pure delay of the cowl command",
        "spec": {"effects": {"actuator": True}},
        "key": "effects.actuator_delay_steps", "values": [0, 1, 2, 3], "unit": "steps"},
    "fuel-lag": {
        "what": "fuel thermal lag kappa (tau = kappa / rdot^2), no instant share",
        "spec": {"effects": {"fuel_lag": True}, "params": {"beta": 0.0}},
        "key": "params.kappa_m2_s", "values": [1e-9, 5e-8, 1e-7, 2e-7, 4e-7], "unit": "m^2/s"},
    "sensor-noise": {
        "what": "relative noise of the thrust measurement (std)",
        "spec": {"effects": {"sensors": True}},
        "key": "params.noise_thrust", "values": [0.0, 0.005, 0.01, 0.02, 0.03, 0.05], "unit": ""},
    "sensor-lag": {
        "what": "first-order lag of the thrust measurement (time constant tau_thrust_s)",
        "spec": {"effects": {"sensors": True}},
        "key": "params.tau_thrust_s", "values": [0.0, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0], "unit": "s"},
    "climb": _ramp("climb from 23 km to the end altitude over the run, command at 40 % of the "
                   "reachable range along it, bounds following the flight condition",
                   23000.0, [23000.0, 26000.0, 30000.0, 33000.0, 36000.0]),
    "climb-frozen": _ramp("the climb of 'climb' with the normalization bounds frozen at step 0 "
                          "(effects.bounds = frozen): what the controllers' robustness owes to "
                          "bounds that follow the flight condition",
                          23000.0, [23000.0, 26000.0, 30000.0, 33000.0, 36000.0], frozen=True),
    "descent": _ramp("descent from 36 km to the end altitude over the run, command at 40 % of the "
                     "reachable range along it, bounds following the flight condition",
                     36000.0, [36000.0, 32000.0, 28000.0, 23000.0]),
    "descent-frozen": _ramp("the descent of 'descent' with the normalization bounds frozen at "
                            "step 0", 36000.0, [36000.0, 32000.0, 28000.0, 23000.0], frozen=True),
    "wrong-model": {
        "what": "normalization bounds from a wrong combustion model: the bounds' alpha, x1 to x3 "
                "the nominal (the plant's alpha ~ N(4.44e-7, 4.44e-8))",
        "spec": {"effects": {"bounds_model": "model"}},
        "key": "params.model_alpha", "values": [4.44e-7, 6.66e-7, 8.88e-7, 1.332e-6],
        "unit": "m/s/Pa^n"},
    "effectiveness-fault": {
        "what": "cowl effectiveness lost at step 500 (k_e x fault_ke; the ideal actuator on, no "
                "lag, as the faults built-in: without it the fault never reaches the cowl)",
        # the actuator switch is what applies k_e (sfrj/loop.py _plant_solve): before it was set
        # here, this sweep's fault was inert and its README row measured the nominal plant
        "spec": {"effects": {"actuator": True, "faults": ["effectiveness"]},
                 "params": {"fault_step": 500.0}},
        "key": "params.fault_ke", "values": [1.0, 0.8, 0.6, 0.4, 0.2], "unit": ""},
    "throat-fault": {
        "what": "nozzle throat radius changed at step 500 by fault_throat (deposition: < 0)",
        "spec": {"effects": {"faults": ["throat"]}, "params": {"fault_step": 500.0}},
        "key": "params.fault_throat", "values": [0.0, -0.05, -0.1, -0.2, -0.3], "unit": ""},
}

#: the controllers compared by default (the set of the README's full study; ``dmac-incr-lag``
#: was measured beside it with ``--controllers dmac-incr-lag --no-pi-family``: the draws are the
#: same, common random numbers)
DEFAULT_CONTROLLERS = ("pi", "pi-raw", "pi-normalized", "pi-scheduled", "dmac", "dmac-paper",
                       "dmac-incr", "dmac-incr-affine")
#: the PI family of the trade-off plane: ``pi-raw`` (fixed gains in physical units, the
#: "fixed-gain controller" of most readers) with both gains times these factors, from
#: aggressive to conservative (docs/controller.md §12.4)
PI_FAMILY = ("pi-raw", (2.0, 0.5, 0.3))  # x 1: the pi-raw controller of the main sweep
#: the rate a controller must hold (the threshold table)
THRESHOLD = 0.95


def effect_spec(effect: str, controllers, draws: int, steps: int, seed: int = 0) -> dict:
    """The raw grid spec of one effect's sweep: magnitude x controller x ``draws``."""
    e = EFFECTS[effect]
    spec = copy.deepcopy(_BASE)
    for key, value in e["spec"].items():
        if isinstance(value, dict) and key != "commands":  # a command rule replaces the step
            spec.setdefault(key, {}).update(copy.deepcopy(value))
        else:
            spec[key] = copy.deepcopy(value)
    what = e["what"]
    if "fault_step" in spec.get("params", {}):
        # the faults at mid-run (step 500 of the default 1000): a run of --steps 200 faults at
        # 100, where a fault at 500 would never happen (refused as inert)
        spec["params"]["fault_step"] = float(int(steps) // 2)
        what = what.replace("step 500", f"step {int(steps) // 2}")
    spec.update(name=f"adaptation-{effect}", steps=int(steps), seed=int(seed),
                description=f"adaptation study: {what}")
    spec["grid"] = {"draws": int(draws), e["key"]: list(e["values"]),
                    "controller": list(controllers)}
    from sfrj.control import PRESETS

    if "bounds" in spec.get("effects", {}) and not any(PRESETS[c].follows_bounds()
                                                       for c in controllers):
        # none of these controllers' normalizations follows the bounds: frozen is the
        # following sweep's run, bitwise (a spec that sets it is refused as inert)
        del spec["effects"]["bounds"]
    return spec


def family_spec(effect: str, draws: int, steps: int, seed: int = 0) -> dict:
    """The raw grid spec of one effect's PI family: magnitude x ``gain_scale`` x ``draws``
    (controller :data:`PI_FAMILY`'s preset)."""
    spec = effect_spec(effect, [PI_FAMILY[0]], draws, steps, seed)
    spec["name"] = f"adaptation-{effect}-pi-family"
    spec["controller"] = PI_FAMILY[0]
    del spec["grid"]["controller"]
    spec["grid"]["controller_options"] = {"gain_scale": list(PI_FAMILY[1])}
    return spec


def _unreached(spec: dict) -> str | None:
    """None where the sweep's effect reaches a controller of ``spec``, else why not (e.g. the
    bounds' model for controllers that do not normalize): such a sweep is not run."""
    try:
        resolve(spec)
    except Inert as exc:
        return str(exc)
    return None


def thresholds(rows: list[dict], values: list) -> float | None:
    """The largest swept value up to which the rate stays >= :data:`THRESHOLD` (walking up
    from the first value); None if it fails already at the first."""
    rate = {r["value"]: r["rate"] for r in rows}
    ok = None
    for v in values:
        if rate.get(v) is None or rate[v] < THRESHOLD:
            break
        ok = v
    return ok


def reading(rows: list[dict], values: list, nominal) -> dict:
    """A controller's reading of one sweep with its uncertainty (issue 23 item 5): walking
    from the ``nominal`` value both ways, the range ``[holds_from, holds_to]`` of magnitudes held
    at >= :data:`THRESHOLD` (None where the nominal value already fails), the rate and its 95 %
    Wilson interval at each end, and at the first value beyond each end that fails (None: the
    sweep ends first). ``holds_up_to`` (:func:`thresholds`) walks from the first value."""
    by = {r["value"]: r for r in rows}
    i0 = values.index(nominal)

    def ok(v):
        r = by.get(v)
        return r is not None and r["rate"] is not None and r["rate"] >= THRESHOLD

    def point(v):
        if v is None:
            return None
        r = by.get(v) or {}
        ci = r.get("ci95") or (None, None)
        return {"value": v, "rate": r.get("rate"), "ci95": [ci[0], ci[1]]}

    out = {"nominal": nominal}
    for side, seq in (("to", values[i0:]), ("from", values[i0::-1])):
        held = None
        fail = None
        for v in seq:
            if not ok(v):
                fail = v
                break
            held = v
        out[f"holds_{side}"] = held
        out[f"at_{side}"] = point(held)
        out[f"fails_{'after' if side == 'to' else 'before'}"] = point(fail)
    return out


def _rows(c, by: list[str]) -> list[dict]:
    rows = []
    for g in summarize_by(c.cases, c.name, by):
        # the rate over the feasible cases: a command the plant cannot reach (with this
        # draw's alpha, eta_c and the effect) fails every controller alike
        rows.append({**{k: g["group"][k] for k in by}, "cases": g["cases"],
                     "feasible_cases": g["feasible_cases"], "converged": g["converged_feasible"],
                     "rate": g["rate_feasible"], "ci95": g["ci95_feasible"],
                     "rate_all": g["rate"], "settle_step_median": g["settle_step_median"]})
    return rows


def run_study(out, *, controllers=DEFAULT_CONTROLLERS, effects=None, draws: int = 200,
              steps: int = 1000, seed: int = 0, backend: str = "local", jobs=None,
              progress: bool = True, pi_family: bool = True) -> dict:
    """Run every effect's sweep into ``out`` and write the summary, thresholds and figures;
    with ``pi_family`` also each effect's PI family (:data:`PI_FAMILY`) and the trade-off
    plane (``OUT/figures/<effect>-tradeoff.png``)."""
    out = Path(out)
    effects = list(EFFECTS) if effects is None else list(effects)
    for e in effects:
        if e not in EFFECTS:
            raise BadInput("--effects", e, "comma-separated effects: " + ", ".join(EFFECTS))

    for c in controllers:
        if not known(c):
            raise BadInput("--controllers", c, "comma-separated presets (" + ", ".join(
                CONTROLLERS) + "), entry points or module:NAME controllers")
    summary = {"draws": draws, "steps": steps, "seed": seed, "controllers": list(controllers),
               "threshold_rate": THRESHOLD, "effects": {}}
    for e in effects:
        spec = effect_spec(e, controllers, draws, steps, seed)
        why = _unreached(spec)
        if why is not None:
            summary["effects"][e] = {"what": EFFECTS[e]["what"], "key": EFFECTS[e]["key"],
                                     "not_reached": why}
            continue
        c = api.run(spec, out=out / e, backend=backend, jobs=jobs, progress=progress)
        name = c.spec["grid"]["axes"][0]["name"]
        rows = [dict(r, value=r.pop(name)) for r in _rows(c, [name, "controller"])]
        values = EFFECTS[e]["values"]
        es = summary["effects"][e] = {
            "what": EFFECTS[e]["what"], "key": EFFECTS[e]["key"], "unit": EFFECTS[e]["unit"],
            "values": values, "nominal": EFFECTS[e].get("nominal", values[0]), "rows": rows,
            "holds_up_to": {ctrl: thresholds([r for r in rows if r["controller"] == ctrl],
                                             values) for ctrl in controllers},
            "readings": {ctrl: reading([r for r in rows if r["controller"] == ctrl], values,
                                       EFFECTS[e].get("nominal", values[0]))
                         for ctrl in controllers}}
        figure(es, e, out / "figures" / f"{e}.png")
        fspec = family_spec(e, draws, steps, seed) if pi_family else None
        why = None if fspec is None else _unreached(fspec)
        if why is not None:
            es["pi_family"] = {"controller": PI_FAMILY[0], "not_reached": why}
        elif pi_family:
            f = api.run(fspec, out=out / f"{e}-pi-family",
                        backend=backend, jobs=jobs, progress=progress)
            frows = [dict(r, value=r.pop(name), gain_scale=r.pop("controller_options_gain_scale"))
                     for r in _rows(f, [name, "controller_options_gain_scale"])]
            es["pi_family"] = {
                "controller": PI_FAMILY[0], "rows": frows,
                "points": [_plane_point(frows, values, "gain_scale", g, es["nominal"])
                           for g in PI_FAMILY[1]]}
            if PI_FAMILY[0] in controllers:  # x 1 is the main sweep's own pi-raw
                one = _plane_point(rows, values, "controller", PI_FAMILY[0], es["nominal"])
                one = {"gain_scale": 1.0, **{k: v for k, v in one.items() if k != "controller"}}
                es["pi_family"]["points"] = sorted(es["pi_family"]["points"] + [one],
                                                   key=lambda p: -p["gain_scale"])
            es["adaptive_points"] = [_plane_point(rows, values, "controller", ctrl,
                                                  es["nominal"]) for ctrl in controllers]
            tradeoff_figure(es, e, out / "figures" / f"{e}-tradeoff.png")
        # the effects share their programs (campaigns.execution.engine.program): kept, unless the
        # process's memory maps near Linux's limit (campaigns/model/jaxcache.py, MEMO_MAX)
        jaxcache.release_if_crowded()
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, default=json_number),
                      parents=True)
    lines = [",".join(THRESHOLD_COLUMNS)]
    for e, s in summary["effects"].items():
        for ctrl, v in s.get("holds_up_to", {}).items():
            lines.append(",".join(_csv(x) for x in _threshold_row(e, ctrl, v, s)))
    atomic_write_text(out / "thresholds.csv", "\n".join(lines) + "\n", parents=True)
    return summary


#: thresholds.csv: the walk-up threshold (as before), the two-sided reading around the nominal
#: value, and the rates with their 95 % Wilson intervals at the threshold and at the first
#: failing value after it
THRESHOLD_COLUMNS = ("effect", "controller", "holds_up_to", "unit", "holds_from", "holds_to",
                     "rate_at_threshold", "ci95_lo", "ci95_hi", "first_failure",
                     "first_failure_rate", "first_failure_ci95_lo", "first_failure_ci95_hi")


def _threshold_row(effect: str, ctrl: str, v, s: dict) -> list:
    r = s["readings"][ctrl]
    rows = {x["value"]: x for x in s["rows"] if x["controller"] == ctrl}
    at = rows.get(v) or {}
    ci = at.get("ci95") or (None, None)
    values = s["values"]
    nxt = (values[0] if v is None else
           next((x for x in values[values.index(v) + 1:]), None))
    nr = rows.get(nxt) or {}
    nci = nr.get("ci95") or (None, None)
    return [effect, ctrl, v, s["unit"], r["holds_from"], r["holds_to"], at.get("rate"), ci[0],
            ci[1], nxt, nr.get("rate"), nci[0], nci[1]]


def _csv(x) -> str:
    if x is None:
        return ""
    return repr(x) if isinstance(x, float) else str(x)  # every digit (shortest round trip)


def _plane_point(rows: list[dict], values: list, key: str, which, nominal) -> dict:
    """One point of the trade-off plane: the median settle step without the effect (at its
    ``nominal`` value) and the largest tolerated magnitude (:func:`thresholds`)."""
    mine = [r for r in rows if r[key] == which]
    first = next((r for r in mine if r["value"] == nominal), None)
    return {key: which, "nominal_settle_step": None if first is None else
            first["settle_step_median"], "holds_up_to": thresholds(mine, values)}


def tradeoff_figure(es: dict, effect: str, path: Path) -> Path:
    """The trade-off plane: nominal median settle step against the largest magnitude held at
    95 % (its index among the swept values: -1 where even the first fails), the PI family's
    curve and each controller's point."""
    plt = pyplot()
    values = es["values"]
    idx = {v: i for i, v in enumerate(values)}

    def y(p):
        return -1 if p["holds_up_to"] is None else idx[p["holds_up_to"]]

    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    fam = [p for p in es["pi_family"]["points"] if p["nominal_settle_step"] is not None]
    ax.plot([p["nominal_settle_step"] for p in fam], [y(p) for p in fam], "k.-",
            label=f"{es['pi_family']['controller']} x gain_scale")
    for p in fam:
        ax.annotate(f"x{p['gain_scale']:g}", (p["nominal_settle_step"], y(p)), fontsize=7,
                    xytext=(3, 3), textcoords="offset points")
    # markers that do not hide each other: one shape per controller, and points that coincide
    # spread sideways by a few printer's points (their value stays in the legend's order)
    from matplotlib.transforms import offset_copy

    shapes = "osD^vPX*<>ph"
    seen: dict = {}
    points = [(p["nominal_settle_step"], y(p)) for p in es["adaptive_points"]
              if p["nominal_settle_step"] is not None]
    if points:
        # the markers below are drawn through an offset transform, which matplotlib leaves
        # out of the data limits: without this a controller beyond the family's range (a
        # tuned gain, docs/tuning.md) would fall outside the axes
        ax.update_datalim(points)
        ax.autoscale_view()
    ax.margins(0.06)
    for i, p in enumerate(es["adaptive_points"]):
        if p["nominal_settle_step"] is None:
            continue
        at = (p["nominal_settle_step"], y(p))
        k = seen.get(at, 0)
        seen[at] = k + 1
        shift = offset_copy(ax.transData, fig=fig, x=7.0 * k, y=0.0, units="points")
        ax.plot(*at, shapes[i % len(shapes)], ms=8, mfc="none" if k else None, mew=1.5,
                transform=shift, label=p["controller"])
    ax.set_yticks(range(-1, len(values)), ["fails"] + [f"{v:g}" for v in values])
    ax.set_ylim(-1.5, len(values) - 0.5)
    unit = es["unit"]
    ax.set(xlabel=f"median settle step without the effect ({es['key']} = {es['nominal']:g})",
           ylabel="largest magnitude held at 95 %" + (f" [{unit}]" if unit else ""),
           title=f"{effect}: speed against robustness")
    ax.legend(fontsize=8)
    return atomic_write_figure(fig, path)


def json_number(x):
    """``json.dumps``'s default for the study's numbers (NaN as null)."""
    if isinstance(x, float) and math.isnan(x):
        return None
    return float(x) if hasattr(x, "__float__") else str(x)


def figure(effect_summary: dict, effect: str, path: Path) -> Path:
    """Rate (95 % Wilson band) against the magnitude, one line per controller."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    values = effect_summary["values"]
    x = list(range(len(values)))
    for ctrl in sorted({r["controller"] for r in effect_summary["rows"]}):
        rows = {r["value"]: r for r in effect_summary["rows"] if r["controller"] == ctrl}
        rate = [rows[v]["rate"] for v in values]
        lo = [rows[v]["ci95"][0] for v in values]
        hi = [rows[v]["ci95"][1] for v in values]
        (line,) = ax.plot(x, rate, "o-", label=ctrl)
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    ax.axhline(THRESHOLD, color="k", ls=":", lw=0.8)
    ax.set_xticks(x, [f"{v:g}" for v in values])
    unit = effect_summary["unit"]
    ax.set(xlabel=f"{effect_summary['key']}" + (f" [{unit}]" if unit else ""),
           ylabel="convergence rate", ylim=(-0.02, 1.02), title=f"{effect}: {effect_summary['what']}")
    ax.legend(fontsize=8)
    return atomic_write_figure(fig, path)
