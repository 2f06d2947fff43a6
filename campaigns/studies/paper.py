"""The paper-vs-model table: every result of the paper next to this model's, measured.

One row per result of Oveissi et al. (arXiv 2601.01683): Fig. 3 (step), Fig. 4 (double step),
Fig. 5 (sensitivity), Fig. 6 / MC1 (``mc-alpha-eta``), Fig. 7 / MC2 (``mc-altitude-thrust``, the
paper's layout, and ``mc-altitude-staircase``, the project's earlier reading), with the paper's
number or statement and the three controllers' (``dmac-paper``, ``dmac``, ``pi``), each from a
campaign run of the current code, plus the sigma_v readings of ``dmac-paper`` and the failure
pattern of MC2 (altitude bin x command level, and a scatter like the paper's Fig. 7a).

    python -m campaigns.studies.paper --out results/paper                # full size, ~10 min, 2 cores
    python -m campaigns.studies.paper --out DIR --size small --markdown t.md   # the tested analogue

``--size small`` runs every campaign at 20 cases (one for the step campaigns) x 200 steps with
a 20-step convergence window; ``tests/test_paper.py`` regenerates it and compares it with
``docs/paper-small.md``, so the table cannot go stale silently. The full-size table is the one in
the README ("Paper vs model") and in ``docs/paper.md``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..api import run
from ..core.atomic import atomic_write_figure, atomic_write_text
from ..execution.engine import reachable_range, spec_equilibrium
from ..results.figures import pyplot
from ..specs.fields import PARAMS

CONTROLLERS = ("dmac-paper", "dmac", "pi")

#: the paper's results (its numbers and statements, as the project's specs quote them)
PAPER = {
    "step": "Fig. 3: thrust follows the 100 N step at 30 km (no settling time, overshoot or "
            "final error is quoted)",
    "double-step": "Fig. 4: follows 100 N, then 110 N from k = 200 (no number quoted)",
    "sensitivity": "Fig. 5: R_Theta, lambda, R_1, R_2 varied one at a time (no number quoted)",
    "mc-alpha-eta": "195/200 = 97.5 %",
    "mc-altitude-thrust": "177/200 = 88.5 %; \"divergence primarily for low thrust commands "
                          "at lower altitudes\", \"consistently accurate\" for 50 N < T < 200 N",
    "mc-altitude-staircase": "(not the paper's layout: the project's earlier reading of Fig. 7)",
}

#: altitude bins [km] and command-level bins of the failure table
ALT_BINS_KM = (23.0, 25.6, 28.2, 30.8, 33.4, 36.0)
LEVEL_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
THRUST_BINS_N = (0.0, 50.0, 100.0, 150.0, 200.0, 400.0)


@dataclass(frozen=True)
class Run:
    """One campaign run of the table: built-in ``campaign`` with ``controller`` and overrides."""

    key: str
    campaign: str
    controller: str
    sets: tuple[tuple[str, object], ...] = ()
    seed: int = 0
    histories: str = "all"
    small: dict = field(default_factory=dict, compare=False)

    def overrides(self) -> dict:
        out = {"controller": self.controller, "seed": self.seed, "histories": self.histories}
        out.update(dict(self.sets))
        out.update(self.small)
        return out

    def cli(self, size: str = "full") -> str:
        """The command line that runs it (``sfrj`` is ``python -m campaigns.cli``)."""
        parts = ["sfrj campaign run", self.campaign, f"--controller {self.controller}"]
        if self.seed:
            parts.append(f"--seed {self.seed}")
        for k, v in self.sets:
            parts.append(f"--set {k}={_toml(v)}")
        if size == "small":
            parts += [f"--set {k}={_toml(v)}" for k, v in self.small.items()]
        return " ".join(parts)


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ",".join(_toml(x) for x in v) + "]"
    return str(v)


def _small(campaign: str) -> dict:
    """The small-size overrides of a campaign (20 cases, 200 steps, a 20-step window)."""
    out = {"steps": 200, "convergence.window": 20}
    if campaign == "double-step":
        out["commands.segment_steps"] = [40, 160]
    if campaign in ("mc-alpha-eta", "mc-altitude-thrust", "mc-altitude-staircase"):
        out.update(cases=20, chunk=20)
    return out


def plan(size: str = "full") -> list[Run]:
    """Every run the table needs."""
    runs = []
    for name in ("step", "double-step", "mc-alpha-eta", "mc-altitude-thrust",
                 "mc-altitude-staircase"):
        for c in CONTROLLERS:
            runs.append(Run(f"{name}/{c}", name, c))
    for c in ("dmac-paper", "dmac"):
        runs.append(Run(f"sensitivity/{c}", "sensitivity", c))
    for c in CONTROLLERS:  # the other margin reading of MC2
        runs.append(Run(f"mc-altitude-thrust-relative/{c}", "mc-altitude-thrust", c,
                        (("commands.margin_mode", "relative"),)))
    for name in ("step", "mc-alpha-eta", "mc-altitude-thrust", "mc-altitude-staircase"):
        runs.append(Run(f"{name}/dmac-paper-std", name, "dmac-paper",
                        (("controller_options.noise_variance", False),)))
    if size == "small":
        runs = [Run(r.key, r.campaign, r.controller, r.sets, r.seed, r.histories,
                    _small(r.campaign)) for r in runs]
    return runs


def run_all(out, size: str = "full", progress: bool = False) -> dict:
    """Run (or continue) every run of :func:`plan` under ``out``; ``{key: Campaign}``."""
    out = Path(out)
    res = {}
    for r in plan(size):
        res[r.key] = run(r.campaign, out=out / r.key.replace("/", "--"), progress=progress,
                         **{"controller": r.controller, "seed": r.seed,
                            "histories": r.histories},
                         **{k: v for k, v in {**dict(r.sets), **r.small}.items()})
    return res


# ----------------------------------------------------------------------------- metrics


def _rate(c) -> str:
    s = c.summary()
    lo, hi = s["ci95"]
    return (f"{s['converged']}/{s['cases']} = {100 * s['rate']:.1f} % "
            f"({100 * lo:.1f}–{100 * hi:.1f})")


def step_metrics(c, segment: int = 0) -> dict:
    """Settling time (to stay inside the 1 % band to the segment's end) [s], overshoot past the
    command in the direction of travel [N and % of the step], final error [N] of one segment of
    the first case."""
    cases = c.cases
    row = cases.iloc[0]
    h = c.histories([int(row.case_id)], columns=["k", "thrust_N", "command_N"])
    seg = np.concatenate([[0], np.cumsum(list(row.segment_steps))])
    a, b = int(seg[segment]), int(seg[segment + 1])
    y = h["thrust_N"].to_numpy()
    r = float(h["command_N"].to_numpy()[a])
    y0 = float(y[a - 1]) if a > 0 else float(y[0])
    s = np.sign(r - y0) or 1.0
    over = max(0.0, float(np.max(s * (y[a:b] - r))))
    settle = int(list(row.segment_settle_steps)[segment])
    dt = float(c.spec["dt_s"])
    return {"settle_s": settle * dt if settle >= 0 else float("nan"), "overshoot_N": over,
            "overshoot_pct_of_step": 100.0 * over / abs(r - y0) if r != y0 else 0.0,
            "final_error_N": abs(float(y[b - 1]) - r), "start_N": y0, "command_N": r,
            "converged": bool(row.converged)}


def _fmt_step(m: dict) -> str:
    if not np.isfinite(m["settle_s"]):
        return f"not settled; final error {m['final_error_N']:.2f} N"
    return (f"settle {m['settle_s']:.2f} s, overshoot {m['overshoot_N']:.2f} N "
            f"({m['overshoot_pct_of_step']:.0f} % of the {abs(m['command_N'] - m['start_N']):.1f}"
            f" N step), final error {m['final_error_N']:.3f} N")


def sensitivity_metrics(c) -> pd.DataFrame:
    """Per swept hyperparameter: converged values, settle steps over the values, and the largest
    thrust difference from the nominal-hyperparameter run [N] (the run is the same for all)."""
    cases = c.cases
    h = c.histories(columns=["case_id", "k", "thrust_N"])
    th = h.pivot(index="case_id", columns="k", values="thrust_N")
    rows = []
    for name, g in cases.groupby("varied", sort=False):
        nominal = g.loc[np.isclose(g["varied_value"], PARAMS[name][0]), "case_id"]
        ref = th.loc[int(nominal.iloc[0])].to_numpy() if len(nominal) else None
        dev = [float(np.nanmax(np.abs(th.loc[int(i)].to_numpy() - ref))) if ref is not None
               else float("nan") for i in g["case_id"]]
        settle = g.loc[g["converged"], "settle_step"]
        rows.append({"param": name, "values": len(g), "converged": int(g["converged"].sum()),
                     "settle_min": int(settle.min()) if len(settle) else -1,
                     "settle_max": int(settle.max()) if len(settle) else -1,
                     "max_dthrust_N": max(dev)})
    return pd.DataFrame(rows)


def _fmt_sens(df: pd.DataFrame) -> str:
    names = {"R_theta": "R_Θ", "lam": "λ", "R_1": "R_1", "R_2": "R_2"}
    parts = []
    for r in df.itertuples(index=False):
        settle = (f"settle {r.settle_min}–{r.settle_max} steps" if r.settle_min >= 0
                  else "none settled")
        parts.append(f"{names.get(r.param, r.param)}: {r.converged}/{r.values} converged, "
                     f"{settle}, max Δthrust {r.max_dthrust_N:.2g} N")
    return "; ".join(parts)


def mc1_split(c) -> dict:
    """Where MC1's failures sit: the draws whose thrust at the nominal cowl (the cold start,
    k = 0) is below the command, against those above."""
    cases = c.cases
    h = c.histories(columns=["case_id", "k", "thrust_N"])
    f0 = h[h["k"] == 0].set_index("case_id")["thrust_N"]
    cmd = cases.set_index("case_id")["commands_N"].map(lambda v: v[0])
    below = (f0 < cmd).reindex(cases["case_id"]).to_numpy()
    fail = ~cases["converged"].to_numpy(bool)
    return {"below": int(below.sum()), "fail_below": int((fail & below).sum()),
            "above": int((~below).sum()), "fail_above": int((fail & ~below).sum())}


def _fmt_mc1(c) -> str:
    s = mc1_split(c)
    return (f"{_rate(c)}; failures: {s['fail_below']} of the {s['below']} draws with "
            f"F(r̄_0) < 100 N, {s['fail_above']} of the {s['above']} above")


def segments(c) -> pd.DataFrame:
    """One row per (case, command segment): ``case_id, segment, altitude_km, command_N, level``
    (the command's place in the reachable range at that altitude, 0 = F_min, 1 = F_max, the
    range the commands were drawn from), ``ok`` (that segment converged) and ``case_ok``."""
    cases = c.cases
    lo, hi = reachable_range(cases["altitude_m"].to_numpy(float), mach=c.spec["mach"],
                             equilibrium=spec_equilibrium(c.spec))
    rows = []
    for i, row in enumerate(cases.itertuples(index=False)):
        ok = list(row.segment_converged)
        for j, r in enumerate(row.commands_N):
            rows.append({"case_id": int(row.case_id), "segment": j,
                         "altitude_km": row.altitude_m / 1e3, "command_N": float(r),
                         "level": (float(r) - lo[i]) / (hi[i] - lo[i]),
                         "ok": bool(ok[j]) if j < len(ok) else False,
                         "case_ok": bool(row.converged)})
    return pd.DataFrame(rows)


def failure_table(seg: pd.DataFrame, by: str = "level") -> pd.DataFrame:
    """Failed / total segments by altitude bin (rows) x command bin (columns): ``by = "level"``
    (place in the reachable range) or ``"thrust"`` (the command in N)."""
    col, bins = (("level", LEVEL_BINS) if by == "level" else ("command_N", THRUST_BINS_N))
    alt = pd.cut(seg["altitude_km"], ALT_BINS_KM, include_lowest=True)
    lev = pd.cut(seg[col].clip(bins[0], bins[-1]), bins, include_lowest=True)
    fail = pd.crosstab(alt, lev, values=~seg["ok"], aggfunc="sum", dropna=False).fillna(0)
    total = pd.crosstab(alt, lev, dropna=False)
    out = pd.DataFrame(index=total.index, columns=total.columns, dtype=object)
    for a in total.index:
        for b in total.columns:
            n = int(total.loc[a, b])
            out.loc[a, b] = f"{int(fail.loc[a, b])}/{n}" if n else "·"
    unit = "" if by == "level" else " N"
    out.index = [f"{a:.1f}–{b:.1f} km" for a, b in zip(ALT_BINS_KM[:-1], ALT_BINS_KM[1:],
                                                         strict=True)]
    out.columns = [f"{a:g}–{b:g}{unit}" for a, b in zip(bins[:-1], bins[1:], strict=True)]
    return out


def _fmt_mc2(c) -> str:
    seg = segments(c)
    bad = seg[~seg["ok"]]
    first = seg[seg["segment"] == 0]
    text = _rate(c)
    if bad.empty:
        return f"{text}; no failure"
    what = "failed segments" if seg["segment"].max() > 0 else "failures"
    where = (f"{what}: {len(bad)}, at {bad['altitude_km'].min():.1f}–"
             f"{bad['altitude_km'].max():.1f} km, commands {bad['command_N'].min():.0f}–"
             f"{bad['command_N'].max():.0f} N at level {bad['level'].min():.2f}–"
             f"{bad['level'].max():.2f} of the reachable range")
    if seg["segment"].max() > 0:
        nb = int((~first['ok']).sum())
        where += f"; {nb} of them first segments"
    return f"{text}; {where}"


# ----------------------------------------------------------------------------- the table


def _md(rows: list[list[str]], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


WHY = {
    "step": "All three follow the step. dmac-paper's larger overshoot and final error are its "
            "excitation: σ_v read as a variance (std 0.032 on u) jitters the thrust by about "
            "0.2 N (with the std reading: 0.002 N, see the σ_v table). PI settles fastest: the "
            "plant is quasi-static and monotone, so a fixed gain tuned once at 30 km is enough.",
    "double-step": "As the step: all three follow both steps; dmac-paper carries its excitation "
                   "jitter, PI is fastest.",
    "sensitivity": "λ and R_Θ change little; R_1, R_2 change the speed (only R_2/R_1 matters, "
                   "notebook 02). PI has none of these hyperparameters.",
    "mc-alpha-eta": "dmac-paper fails where the bias-free model's secant DC gain has the wrong "
                    "sign: the draws whose thrust at the nominal cowl is below 100 N "
                    "(docs/results.md §1). dmac's guard and centred bounds remove that.",
    "mc-altitude-thrust": "dmac-paper's failures are commands near the middle of the reachable "
                          "range, where the normalized command and the equilibrium input share "
                          "a sign (the secant mechanism), at every altitude: not the paper's "
                          "low-thrust, low-altitude pattern.",
    "mc-altitude-staircase": "A case passes only if all five segments do; dmac-paper's failures "
                             "are first segments (the cold start), in the same mid-range band.",
}


def build(res: dict, size: str = "full") -> dict:
    """The tables (markdown strings) from the runs of :func:`run_all`: ``paper`` (one row per
    result), ``sigma_v`` (dmac-paper's two readings), ``failures_level`` and
    ``failures_thrust`` (MC2, dmac-paper)."""
    by_key = {r.key: r for r in plan(size)}

    def cmd(key):
        return "`" + by_key[key].cli(size) + "`"

    rows = []
    for name, label in (("step", "Fig. 3 step"), ("double-step", "Fig. 4 double step")):
        cells = []
        for c in CONTROLLERS:
            seg = 0 if name == "step" else 1
            cells.append(_fmt_step(step_metrics(res[f"{name}/{c}"], seg)))
        rows.append([label, PAPER[name], *cells, cmd(f"{name}/dmac-paper"), WHY[name]])
    rows.append(["Fig. 5 sensitivity", PAPER["sensitivity"],
                 _fmt_sens(sensitivity_metrics(res["sensitivity/dmac-paper"])),
                 _fmt_sens(sensitivity_metrics(res["sensitivity/dmac"])),
                 "— (no DMAC hyperparameters)", cmd("sensitivity/dmac-paper"),
                 WHY["sensitivity"]])
    rows.append(["Fig. 6 / MC1 `mc-alpha-eta`", PAPER["mc-alpha-eta"],
                 *[_fmt_mc1(res[f"mc-alpha-eta/{c}"]) for c in CONTROLLERS],
                 cmd("mc-alpha-eta/dmac-paper"), WHY["mc-alpha-eta"]])
    cells = []
    for c in CONTROLLERS:
        rel = res[f"mc-altitude-thrust-relative/{c}"]
        cells.append(f"{_fmt_mc2(res[f'mc-altitude-thrust/{c}'])}. Relative margin: "
                     f"{_rate(rel)}")
    rows.append(["Fig. 7 / MC2 `mc-altitude-thrust` (the paper's layout)",
                 PAPER["mc-altitude-thrust"], *cells, cmd("mc-altitude-thrust/dmac-paper")
                 + " (relative margin: add `--set commands.margin_mode=relative`)",
                 WHY["mc-altitude-thrust"]])
    rows.append(["Fig. 7, earlier reading `mc-altitude-staircase`",
                 PAPER["mc-altitude-staircase"],
                 *[_fmt_mc2(res[f"mc-altitude-staircase/{c}"]) for c in CONTROLLERS],
                 cmd("mc-altitude-staircase/dmac-paper"), WHY["mc-altitude-staircase"]])
    header = ["result", "paper", "`dmac-paper`", "`dmac`", "`pi`", "command (`--controller C`)",
              "why they differ"]
    paper_md = _md(rows, header)

    srows = []
    for name, fmt in (("step", lambda c: _fmt_step(step_metrics(c))),
                      ("mc-alpha-eta", _fmt_mc1), ("mc-altitude-thrust", _fmt_mc2),
                      ("mc-altitude-staircase", _fmt_mc2)):
        srows.append([f"`{name}`", fmt(res[f"{name}/dmac-paper"]),
                      fmt(res[f"{name}/dmac-paper-std"]), cmd(f"{name}/dmac-paper-std")])
    sigma_md = _md(srows, ["campaign", "σ_v a variance (std √1e-3 = 0.032; the default)",
                           "σ_v a standard deviation (0.001)", "command (std reading)"])
    seg = segments(res["mc-altitude-thrust/dmac-paper"])
    out = {"paper": paper_md, "sigma_v": sigma_md}
    for by in ("level", "thrust"):
        t = failure_table(seg, by)
        out[f"failures_{by}"] = _md([[i, *t.loc[i].tolist()] for i in t.index],
                                    ["altitude \\ command " + ("level" if by == "level"
                                                               else "[N]"), *t.columns])
    return out


def render(tables: dict, size: str = "full") -> str:
    """The tables as one markdown document."""
    what = ("full size (the built-ins as shipped)" if size == "full" else
            "small size (20 cases x 200 steps, window 20; tests/test_paper.py)")
    return "\n\n".join([
        f"<!-- generated by `python -m campaigns.studies.paper --size {size}`: {what} -->",
        "### Paper vs model", tables["paper"],
        "### σ_v: the two readings (`dmac-paper`)", tables["sigma_v"],
        "### MC2 failures of `dmac-paper` (failed/total cases): altitude × command level "
        "(0 = F_min, 1 = F_max at that altitude)", tables["failures_level"],
        "### The same by command [N]", tables["failures_thrust"]]) + "\n"


def nominal_cowl_thrust(altitude_m, spec: dict) -> np.ndarray:
    """Thrust at the nominal cowl at ignition [N] (nominal alpha, eta_c): where u = 0."""
    import jax

    from sfrj.physics import params as P
    from sfrj.physics import plant

    # (this imported `sfrj.params`, `sfrj.plant` and a `campaigns.models` that no longer exist,
    # so the paper's MC2 scatter figure failed)
    pr = P.make_params(altitude=np.asarray(altitude_m, float), mach=spec["mach"])
    solve = jax.jit(plant.solve, static_argnames=("config", "n_iter"))
    out = solve(pr, P.R0_NOMINAL, P.R3_INITIAL, spec_equilibrium(spec))
    return np.asarray(out.thrust)


def scatter(c, path) -> Path:
    """A figure like the paper's Fig. 7: (a) converged / not over (altitude, command) with the
    reachable range, (b) thrust / command of the converged cases."""
    plt = pyplot()
    seg = segments(c)
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6), constrained_layout=True)
    alt = np.linspace(23e3, 36e3, 60)
    lo, hi = reachable_range(alt, mach=c.spec["mach"], equilibrium=spec_equilibrium(c.spec))
    a.fill_between(alt / 1e3, lo, hi, color="0.9", label="reachable range")
    ok = seg["ok"].to_numpy(bool)
    a.scatter(seg["altitude_km"][ok], seg["command_N"][ok], s=14, c="C2",
              label=f"converged ({ok.sum()})")
    a.scatter(seg["altitude_km"][~ok], seg["command_N"][~ok], s=30, c="C3", marker="x",
              label=f"not converged ({(~ok).sum()})")
    a.plot(alt / 1e3, 0.5 * (lo + hi), "k:", lw=0.8, label="middle of the range")
    a.plot(alt / 1e3, nominal_cowl_thrust(alt, c.spec), "b--", lw=0.8,
           label="thrust at the nominal cowl (ignition)")
    a.set(xlabel="altitude [km]", ylabel="command [N]",
          title=f"{c.name}, {c.spec.get('controller')}: {ok.sum()}/{ok.size} converged")
    a.legend(fontsize=8)
    ids = c.cases.loc[c.cases["converged"], "case_id"].to_numpy()
    if len(ids) and c.spec["histories"] == "all":
        h = c.histories(ids, columns=["case_id", "t_s", "thrust_N", "command_N"])
        for _, g in h.groupby("case_id"):
            b.plot(g["t_s"], g["thrust_N"] / g["command_N"], lw=0.5, alpha=0.5)
        tol = c.spec["convergence"]["tol"]
        b.axhspan(1 - tol, 1 + tol, color="0.85", zorder=0)
    b.set(xlabel="t [s]", ylabel="thrust / command", title="converged cases, normalized")
    return atomic_write_figure(fig, Path(path), dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m campaigns.studies.paper", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--out", required=True, help="results folder (one sub-folder per run)")
    p.add_argument("--size", choices=("full", "small"), default="full")
    p.add_argument("--markdown", default=None, help="write the tables here (else stdout)")
    p.add_argument("--figure", default=None, help="write the MC2 scatter (dmac-paper) here")
    args = p.parse_args(argv)
    res = run_all(args.out, args.size)
    text = render(build(res, args.size), args.size)
    if args.markdown:
        atomic_write_text(Path(args.markdown), text, parents=True)
    else:
        sys.stdout.write(text)
    if args.figure:
        scatter(res["mc-altitude-thrust/dmac-paper"], args.figure)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
