"""History plots of the adaptation study's mechanisms (issue "Where adaptation pays", README
"Where adaptation pays"): for each effect, one magnitude where the controllers differ, the
study's own draws rerun with histories kept, and one figure of a draw where the controller that
loses fails (docs/studies.md §9).

:data:`MECHANISMS` holds, per effect of :data:`campaigns.studies.adaptation.EFFECTS`, the magnitude, the
controllers compared and the *loser* (the controller whose failure the figure shows) and
*winner*. :func:`run_mechanisms` runs, per effect, one grid campaign (the effect's spec of
:func:`campaigns.studies.adaptation.effect_spec` with the swept key fixed at that magnitude, ``draws`` draws
x the controllers, histories kept) under ``OUT/<effect>``; draw i is the study's draw i (common
random numbers: every stream takes the draw index, docs/studies.md §1). It then picks the first
draw where the loser fails on a feasible case and the winner converges (if there is none, the
first draw where the winner converges, else draw 0, which the figure and ``mechanisms.json``
say), and plots for each controller on that draw:

1. the relative tracking error of the true thrust, |F - r| / r, on a log axis (floored at 1e-7),
   with the 1 % band of the convergence test;
2. the cowl command u [mm];
3. the identified DC gain of each DMAC (normalized thrust per mm, on a symmetric-log axis; its
   ``dc_gain`` history) and, where the normalization bounds stay those of step 0 and the flight
   condition its own (no trajectory with following bounds), the local slope of the nominal plant
   on the same scale: ``2 k_e s(h, M) / (F_hi - F_lo)``, with s(h, M) [N/mm] the offline
   ``jax.jacfwd`` slope table of ``pi-scheduled`` (docs/controller.md §12.3) along the run's
   altitude and Mach, and F_lo, F_hi the case's step-0 thrust bounds.

The figures go to ``OUT/figures/mechanism-<effect>.png`` and the choices and outcomes to
``OUT/mechanisms.json``.
"""

from __future__ import annotations

import copy
import json
import textwrap
from pathlib import Path

import numpy as np

from .. import api
from ..core.atomic import atomic_write_figure, atomic_write_text
from ..core.errors import BadInput
from ..model import jaxcache
from ..results.figures import pyplot
from .adaptation import EFFECTS, effect_spec, json_number

#: effect -> magnitude, controllers compared, the controller whose failure is shown and the one
#: that holds (both among ``controllers``), and what the figure is meant to show
MECHANISMS: dict[str, dict] = {
    "effectiveness": {
        "value": 6.0, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "dmac-incr-affine",
        "shows": "k_e x 6: pi's loop gain is 6x its tuning (oscillation); dmac's positional "
                 "model fits a secant; the increment model identifies the local slope"},
    "sensor-noise": {
        "value": 0.01, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "pi", "winner": "dmac",
        "shows": "1 % thrust noise: the measurement noise reaches the cowl through the loop gain"},
    "actuator-lag": {
        "value": 0.4, "controllers": ["pi", "dmac", "dmac-paper", "dmac-incr-affine"],
        "loser": "dmac-paper", "winner": "pi",
        "shows": "tau_a = 0.4 s: every loop slows; dmac-paper fails as it does without the lag"},
    "actuator-delay": {
        "value": 3, "controllers": ["pi", "dmac", "dmac-incr-affine", "dmac-incr-lag"],
        "loser": "dmac-incr-affine", "winner": "dmac-incr-lag",
        "shows": "a 3-step delay of the cowl command: the one-input increment model identifies "
                 "B ~ 0 (du_k does not reach dxi_k+1); the lagged regressor (du_k..du_k-3) "
                 "carries the delay"},
    "fuel-lag": {
        "value": 4e-7, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "fuel thermal lag: the thrust keeps drifting after the cowl has settled"},
    "sensor-lag": {
        "value": 10.0, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "a 10 s lag of the thrust measurement: every loop waits for the lagged "
                 "thrust, and the slowest do not settle within the run"},
    "climb": {
        "value": 36000.0, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "climb 23 -> 36 km with bounds following the flight condition"},
    "climb-frozen": {
        "value": 36000.0, "controllers": ["pi", "dmac", "dmac-incr", "dmac-incr-affine"],
        "loser": "dmac", "winner": "dmac-incr-affine",
        "shows": "climb 23 -> 36 km with the bounds of step 0: dmac's bias-free positional model "
                 "fits the secant, whose slope drifts to the wrong sign"},
    "descent": {
        "value": 23000.0, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "descent 36 -> 23 km with bounds following the flight condition"},
    "descent-frozen": {
        "value": 23000.0, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "pi", "winner": "dmac-incr-affine",
        "shows": "descent 36 -> 23 km with the bounds of step 0: the plant gain grows ~4x and a "
                 "fixed gain sees all of it"},
    "wrong-model": {
        "value": 1.332e-6, "controllers": ["pi", "pi-raw", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "bounds from a model with 3x the alpha: the normalized signals are squeezed"},
    "effectiveness-fault": {
        "value": 0.2, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "k_e x 0.2 from step 500 (the actuator on): the cowl must travel 5x as far; "
                 "every loop re-settles, dmac slowest while its positional model re-fits"},
    "throat-fault": {
        "value": -0.2, "controllers": ["pi", "dmac", "dmac-incr-affine"],
        "loser": "dmac", "winner": "pi",
        "shows": "the throat radius x 0.8 from step 500: a thrust step the loops re-settle"},
}


def mechanism_spec(effect: str, draws: int, steps: int, seed: int = 0) -> dict:
    """The raw grid spec of one mechanism: the study's sweep at one magnitude, histories kept."""
    m = MECHANISMS[effect]
    spec = effect_spec(effect, m["controllers"], draws, steps, seed)
    spec["grid"][EFFECTS[effect]["key"]] = [m["value"]]
    spec.update(name=f"mechanism-{effect}", histories="all")
    return spec


def _pick_draw(cases, loser: str, winner: str) -> tuple[int, bool]:
    """The first draw where ``loser`` fails a feasible case and ``winner`` converges, and True;
    else the first draw where ``winner`` converges a feasible case (draw 0 if none), and
    False."""
    lo = cases[cases["controller"] == loser].set_index("draw")
    wi = cases[cases["controller"] == winner].set_index("draw")
    for d in sorted(lo.index):
        if bool(lo.at[d, "feasible"]) and not bool(lo.at[d, "converged"]) and bool(
                wi.at[d, "converged"]):
            return int(d), True
    ok = [d for d in sorted(wi.index) if bool(wi.at[d, "feasible"]) and bool(
        wi.at[d, "converged"])]
    return (int(ok[0]) if ok else 0), False


def _slope_table():
    """The ``pi-scheduled`` slope table s(h, M) [N/mm] as a SciPy interpolant of log(-s) (the
    point clipped into the grid), as :func:`sfrj.reference.reference_slope`, vectorized."""
    from scipy.interpolate import RegularGridInterpolator

    from sfrj import control

    cfg = control.PRESETS["pi-scheduled"]
    H, M = np.asarray(cfg.altitudes_m, float), np.asarray(cfg.machs, float)
    f = RegularGridInterpolator((H, M), np.log(-np.asarray(cfg.slopes, float)))
    return lambda h, m: -np.exp(f(np.column_stack([np.clip(h, H[0], H[-1]),
                                                   np.clip(m, M[0], M[-1])])))


def true_slope(h, case, spec) -> np.ndarray | None:
    """The nominal plant's local slope dF_n/du on the case's step-0 normalization, per step of
    the history ``h`` (see the module docstring); None where the bounds follow a trajectory."""
    eff = spec.get("effects") or {}
    moving = eff.get("trajectory", "constant") != "constant"
    if moving and eff.get("bounds", "follow") == "follow":
        return None
    n = len(h)
    alt = h["altitude_m"].to_numpy() if "altitude_m" in h else np.full(n, case["altitude_m"])
    mach = h["mach"].to_numpy() if "mach" in h else np.full(n, float(spec["mach"]))
    k_e = np.full(n, float(case["k_e"]) if "k_e" in case else 1.0)
    if "fault_ke" in case:  # the effectiveness fault: k_e x fault_ke from fault_step on
        k_e = np.where(h["k"].to_numpy() >= float(case["fault_step"]),
                       k_e * float(case["fault_ke"]), k_e)
    width = float(case["bound_hi_thrust_N"]) - float(case["bound_lo_thrust_N"])
    return 2.0 * k_e * _slope_table()(alt, mach) / width


def run_mechanisms(out, *, effects=None, draws: int = 8, steps: int = 1000, seed: int = 0,
                   progress: bool = True) -> dict:
    """Run each mechanism's campaign into ``OUT/<effect>``, plot its figure, write
    ``OUT/mechanisms.json``; return that summary."""
    out = Path(out)
    effects = list(MECHANISMS) if effects is None else list(effects)
    for e in effects:
        if e not in MECHANISMS:
            raise BadInput("--effects", e, "comma-separated effects: " + ", ".join(MECHANISMS))
    summary = {"draws": draws, "steps": steps, "seed": seed, "effects": {}}
    for e in effects:
        m = MECHANISMS[e]
        c = api.run(mechanism_spec(e, draws, steps, seed), out=out / e, progress=progress)
        cases = c.cases
        draw, found = _pick_draw(cases, m["loser"], m["winner"])
        chosen = cases[cases["draw"] == draw]
        outcome = {r["controller"]: {"case_id": int(r["case_id"]),
                                     "converged": bool(r["converged"]),
                                     "feasible": bool(r["feasible"]),
                                     "settle_step": r["settle_step"]}
                   for _, r in chosen.iterrows()}
        rates = {ctrl: int(g["converged"].sum()) for ctrl, g in cases.groupby("controller")}
        summary["effects"][e] = {**copy.deepcopy(m), "draw": draw, "loser_fails_here": found,
                                 "alpha": float(chosen["alpha"].iloc[0]),
                                 "eta_c": float(chosen["eta_c"].iloc[0]),
                                 "outcome": outcome, "converged_of_draws": rates}
        figure(c, e, chosen, summary["effects"][e], out / "figures" / f"mechanism-{e}.png")
        # the effects share their programs (campaigns.execution.engine.program): kept, unless the
        # process's memory maps near Linux's limit (campaigns/model/jaxcache.py, MEMO_MAX)
        jaxcache.release_if_crowded()
    atomic_write_text(out / "mechanisms.json", json.dumps(summary, indent=1, default=json_number),
                      parents=True)
    return summary


def figure(c, effect: str, chosen, info: dict, path: Path) -> Path:
    """Thrust and command, u, and the identified DC gain (against the nominal plant's local
    slope where it is defined) of each controller on the chosen draw."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True, constrained_layout=True)
    ids = chosen["case_id"].tolist()
    hist = c.histories(case_ids=ids)
    slope_drawn = False
    for (_, case), color in zip(chosen.iterrows(), plt.rcParams["axes.prop_cycle"].by_key()[
            "color"], strict=False):
        h = hist[hist["case_id"] == case["case_id"]].sort_values("k")
        t = h["t_s"].to_numpy()
        tag = "converged" if case["converged"] else "failed"
        label = f"{case['controller']} ({tag})"
        err = np.abs(h["thrust_N"].to_numpy() - h["command_N"].to_numpy()) / np.abs(
            h["command_N"].to_numpy())
        axes[0].plot(t, np.maximum(err, 1e-7), color=color, lw=0.8, label=label)
        axes[1].plot(t, h["u"], color=color, lw=1, label=label)
        g = h["dc_gain"].to_numpy()
        if np.isfinite(g).any():
            axes[2].plot(t, g, color=color, lw=1, label=f"{case['controller']}: identified")
            s = true_slope(h, case, c.spec)
            if s is not None and not slope_drawn:
                axes[2].plot(t, s, "k--", lw=1, label="nominal plant's local slope")
                slope_drawn = True
    axes[0].axhline(0.01, color="k", ls="--", lw=0.8, label="1 % (the convergence band)")
    axes[0].set_yscale("log")
    axes[0].set_ylim(1e-7, 2.0)
    axes[0].set_ylabel("|F - r| / r (true thrust)")
    axes[1].set_ylabel("cowl command u [mm]")
    axes[2].set_yscale("symlog", linthresh=1e-2)
    axes[2].set_ylabel("DC gain [1/mm] (normalized)")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.legend(fontsize=7, loc="best")
    e = EFFECTS[effect]
    pick = (f"draw {info['draw']}" + ("" if info["loser_fails_here"] else
                                      f" (no draw where {info['loser']} fails and "
                                      f"{info['winner']} converges)"))
    head = (f"{effect}: {e['key']} = {info['value']:g}; {pick}: alpha = {info['alpha']:.3g}, "
            f"eta_c = {info['eta_c']:.3f}")
    fig.suptitle("\n".join([head, *textwrap.wrap(info["shows"], 110)]), fontsize=9)
    return atomic_write_figure(fig, path)
