"""Figures of a campaign (matplotlib, Agg): the paper's plots and the Monte Carlo maps.

``history``     closed-loop history of one case like paper Figs. 3-4: command and thrust; u; |z| on
                a log axis; the Theta entries.
``sensitivity`` one panel per swept hyperparameter (paper Fig. 5): thrust of every value.
``scatter``     converged / not over the sampled inputs: (alpha, eta_c) (paper Fig. 6) or
                (altitude, command) per segment (paper Fig. 7).
``histories``   time histories of the converged cases (thrust / command for the altitude campaign).
``convergence`` the running convergence rate against the number of cases (in case-id order) with
                its 95 % Wilson band and half-width; the stopping rule's target and stop point
                where the campaign used ``[stopping]`` (docs/studies.md §5). Any campaign.

:func:`kinds_for` picks what fits a campaign; :func:`render` writes one kind to a PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import BadInput

KINDS = ("history", "sensitivity", "scatter", "histories", "convergence")

#: at most this many cases are drawn in the ``histories`` figure
MAX_TRACES = 200


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _sampled(spec: dict) -> list[str]:
    return [k for k, d in spec["params"].items() if d["dist"] not in ("fixed", "same_as")]


def kinds_for(c) -> list[str]:
    """The figure kinds that fit campaign ``c`` (a :class:`campaigns.api.Campaign`)."""
    spec = c.spec
    hist = spec["histories"] == "all"
    if spec.get("sweep"):
        return ["sensitivity"]
    conv = ["convergence"] if spec.get("stopping") else []
    if _sampled(spec) or spec["commands"]["rule"] != "fixed":
        return ["scatter"] + (["histories"] if hist else []) + conv
    return (["history"] if hist else ["scatter"]) + conv


def _need_histories(c, kind):
    if c.spec["histories"] != "all":
        raise BadInput("kind", kind, "a figure without histories (this campaign kept none: "
                       "rerun with --histories all)")


def history_figure(c, case_id: int | None = None):
    """Closed-loop history of one case (4 panels, like paper Figs. 3-4)."""
    _need_histories(c, "history")
    plt = _plt()
    if case_id is None:
        case_id = int(c.cases["case_id"].iloc[0])
    h = c.histories([case_id])
    if h.empty:
        raise BadInput("--case", case_id, "a case id present in the campaign")
    t = h["t_s"].to_numpy()
    fig, ax = plt.subplots(4, 1, figsize=(7, 9), sharex=True, constrained_layout=True)
    ax[0].plot(t, h["command_N"], "k--", lw=1.2, label="command")
    ax[0].plot(t, h["thrust_N"], "C0", lw=1.2, label="thrust")
    ax[0].set_ylabel("thrust [N]")
    ax[0].legend(loc="best")
    ax[1].plot(t, h["u"], "C1", lw=1.0)
    ax[1].set_ylabel("u [mm]")
    if "z" in h:
        z = np.abs(h["z"].to_numpy(float))
        ax[2].semilogy(t, np.where(z > 0, z, np.nan), "C2", lw=1.0)
    ax[2].set_ylabel("|z|")
    theta = sorted(col for col in h.columns if col.startswith("Theta_"))
    colors = plt.get_cmap("tab20").colors
    for i, col in enumerate(theta):
        ax[3].plot(t, h[col], lw=0.8, color=colors[i % len(colors)],
                   label=col.replace("Theta_", ""))
    ax[3].set_ylabel(r"$\Theta$ entries")
    if 0 < len(theta) <= 20:
        ax[3].legend(ncol=5, fontsize=6, loc="best")
    ax[3].set_xlabel("t [s]")
    row = c.cases.loc[c.cases["case_id"] == case_id].iloc[0]
    fig.suptitle(f"{c.name}: case {case_id} ({row['controller']}, {row['status']})")
    return fig


def sensitivity_figure(c):
    """One panel per swept hyperparameter: the thrust of every value (paper Fig. 5)."""
    plt = _plt()
    cases = c.cases
    names = list(dict.fromkeys(cases["varied"]))
    ncol = 2 if len(names) > 1 else 1
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6 * ncol, 3.2 * nrow), squeeze=False,
                             constrained_layout=True)
    hist = c.histories(columns=["case_id", "t_s", "thrust_N", "command_N"]) \
        if c.spec["histories"] == "all" else None
    for ax, name in zip(axes.flat, names, strict=False):
        sub = cases[cases["varied"] == name]
        if hist is not None:
            for j, row in enumerate(sub.itertuples(index=False)):
                h = hist[hist["case_id"] == row.case_id]
                ax.plot(h["t_s"], h["thrust_N"], color=f"C{j % 10}", lw=1.0,
                        label=f"{name} = {row.varied_value:g}")
            if len(sub):
                h0 = hist[hist["case_id"] == sub["case_id"].iloc[0]]
                ax.plot(h0["t_s"], h0["command_N"], "k--", lw=1.0, label="command")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("thrust [N]")
            ax.legend(fontsize=7, loc="best")
        else:
            ok = sub["converged"].to_numpy(bool)
            x = sub["varied_value"].to_numpy(float)
            y = sub["max_abs_error_late_N"].to_numpy(float)
            ax.loglog(x[ok], y[ok], "o", color="C2", label="converged")
            ax.loglog(x[~ok], y[~ok], "x", color="C3", label="not converged")
            ax.set_xlabel(name)
            ax.set_ylabel("max late |error| [N]")
            ax.legend(fontsize=7)
        ax.set_title(name)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(f"{c.name}: one hyperparameter at a time")
    return fig


def scatter_figure(c):
    """Converged / not over the sampled inputs (paper Figs. 6-7)."""
    plt = _plt()
    cases = c.cases
    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    spec = c.spec
    if spec["commands"]["rule"] != "fixed" or spec["params"]["altitude_m"]["dist"] != "fixed":
        # one point per command segment: (altitude, command), coloured by that segment
        alt, cmd, ok = [], [], []
        for row in cases.itertuples(index=False):
            segs = list(row.segment_converged)
            for j, r in enumerate(row.commands_N):
                alt.append(row.altitude_m / 1e3)
                cmd.append(r)
                ok.append(bool(segs[j]) if j < len(segs) else False)
        alt, cmd, ok = np.array(alt), np.array(cmd), np.array(ok, bool)
        if "thrust_min_N" in cases:
            order = np.argsort(cases["altitude_m"].to_numpy())
            a = cases["altitude_m"].to_numpy()[order] / 1e3
            ax.fill_between(a, cases["thrust_min_N"].to_numpy()[order],
                            cases["thrust_max_N"].to_numpy()[order], color="0.9",
                            label="reachable range")
        ax.scatter(alt[ok], cmd[ok], s=14, c="C2", label=f"converged ({ok.sum()})")
        ax.scatter(alt[~ok], cmd[~ok], s=22, c="C3", marker="x",
                   label=f"not converged ({(~ok).sum()})")
        ax.set_xlabel("altitude [km]")
        ax.set_ylabel("command [N]")
        ax.set_yscale("log")
        ax.set_title(f"{c.name}: segments, {ok.sum()}/{ok.size} converged")
    else:
        sampled = _sampled(spec)
        xs = ("alpha", "eta_c") if {"alpha", "eta_c"} <= set(sampled) else \
            tuple((sampled + ["alpha", "eta_c"])[:2])
        ok = cases["converged"].to_numpy(bool)
        feas = cases["feasible"].to_numpy(bool)
        x, y = cases[xs[0]].to_numpy(float), cases[xs[1]].to_numpy(float)
        ax.scatter(x[ok], y[ok], s=16, c="C2", label=f"converged ({ok.sum()})")
        ax.scatter(x[~ok], y[~ok], s=26, c="C3", marker="x",
                   label=f"not converged ({(~ok).sum()})")
        ax.scatter(x[~feas], y[~feas], s=90, facecolors="none", edgecolors="k", lw=1.0,
                   label=f"command outside the reachable range ({(~feas).sum()})")
        ax.set_xlabel(xs[0])
        ax.set_ylabel(xs[1])
        ax.set_title(f"{c.name}: {ok.sum()}/{ok.size} converged")
    ax.legend(fontsize=8, loc="best")
    return fig


def histories_figure(c):
    """Time histories of the converged cases; thrust / command where commands vary per case."""
    _need_histories(c, "histories")
    plt = _plt()
    cases = c.cases
    all_ids = cases.loc[cases["converged"].to_numpy(bool), "case_id"].to_numpy()
    ids = all_ids[:MAX_TRACES]
    normalized = c.spec["commands"]["rule"] != "fixed"
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    if len(ids):
        h = c.histories(ids, columns=["case_id", "t_s", "thrust_N", "command_N"])
        for _cid, g in h.groupby("case_id", sort=True):
            if normalized:
                ax.plot(g["t_s"], g["thrust_N"] / g["command_N"], lw=0.6, alpha=0.6)
            else:
                ax.plot(g["t_s"], g["thrust_N"], lw=0.6, alpha=0.6)
        if normalized:
            ax.axhline(1.0, color="k", ls="--", lw=1.0)
            tol = c.spec["convergence"]["tol"]
            ax.axhspan(1 - tol, 1 + tol, color="0.85", zorder=0)
            ax.set_ylabel("thrust / command")
        else:
            g = h[h["case_id"] == ids[0]]
            ax.plot(g["t_s"], g["command_N"], "k--", lw=1.0, label="command")
            ax.set_ylabel("thrust [N]")
            ax.legend(loc="best")
    ax.set_xlabel("t [s]")
    ax.set_title(f"{c.name}: {len(ids)} converged cases"
                 + (f" (first {MAX_TRACES} of {len(all_ids)})" if len(all_ids) > MAX_TRACES
                    else ""))
    return fig


def convergence_figure(c):
    """The running convergence rate k(n)/n over the first n cases (case-id order) with its 95 %
    Wilson band (top) and the band's half-width (bottom, log-log); under ``[stopping]`` the
    target half-width, the ``max_fail_rate`` threshold (as a rate, 1 - max_fail_rate) and the
    stop point are marked."""
    from .analysis import wilson

    plt = _plt()
    conv = c.cases["converged"].to_numpy(bool)          # sorted by case_id (Campaign.cases)
    n = np.arange(1, conv.size + 1)
    k = np.cumsum(conv)
    band = np.array([wilson(int(ki), int(ni)) for ki, ni in zip(k, n, strict=True)])
    half = (band[:, 1] - band[:, 0]) / 2
    fig, ax = plt.subplots(2, 1, figsize=(7, 7), sharex=True, constrained_layout=True)
    ax[0].fill_between(n, band[:, 0], band[:, 1], color="C0", alpha=0.25, lw=0,
                       label="95 % Wilson interval")
    ax[0].plot(n, k / n, "C0", lw=1.2, label="convergence rate")
    ax[0].set_ylabel("converged fraction of cases 0..n-1")
    ax[0].set_ylim(-0.02, 1.02)
    ax[1].loglog(n, half, "C0", lw=1.2, label="half-width of the 95 % interval")
    ax[1].set_ylabel("half-width")
    ax[1].set_xlabel("cases n (in case-id order)")
    rule = c.spec.get("stopping") or {}
    if "half_width" in rule:
        ax[1].axhline(rule["half_width"], color="k", ls="--", lw=1.0,
                      label=f"target half-width {rule['half_width']:g}")
    if "max_fail_rate" in rule:
        ax[0].axhline(1 - rule["max_fail_rate"], color="k", ls="--", lw=1.0,
                      label=f"1 - max_fail_rate = {1 - rule['max_fail_rate']:g}")
    if rule:
        for a in ax:
            a.axvline(rule["min_cases"], color="0.5", ls=":", lw=1.0,
                      label=f"min_cases {rule['min_cases']}" if a is ax[1] else None)
    st = c.manifest.get("stopped")
    if st:
        for a in ax:
            a.axvline(st["cases"], color="C3", lw=1.2,
                      label=f"stopped ({st['reason']}) at {st['cases']}" if a is ax[0] else None)
    ax[0].legend(fontsize=8, loc="lower right")
    ax[1].legend(fontsize=8, loc="upper right")
    title = f"{c.name}: {int(k[-1])}/{conv.size} converged"
    fig.suptitle(title + (f", stopped by {st['reason']}" if st else ""))
    return fig


def render(c, kind: str, path, case_id: int | None = None) -> Path:
    """Draw figure ``kind`` of campaign ``c`` into the PNG ``path``."""
    if kind not in KINDS:
        raise BadInput("--kind", kind, "one of auto, " + ", ".join(KINDS))
    if kind == "sensitivity" and not c.spec.get("sweep"):
        raise BadInput("--kind", kind, "sensitivity only for a campaign with a [sweep]")
    if c.cases.empty:
        raise BadInput("DIR", str(c.root), "a campaign with at least one finished chunk")
    fig = {"history": lambda: history_figure(c, case_id),
           "sensitivity": lambda: sensitivity_figure(c),
           "scatter": lambda: scatter_figure(c),
           "histories": lambda: histories_figure(c),
           "convergence": lambda: convergence_figure(c)}[kind]()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from .store import _atomic

    _atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=120))
    _plt().close(fig)
    return path
