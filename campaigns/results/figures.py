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
``heatmap``     convergence rate per cell of a 2-D grid (or two axes of a larger one, ``by``).
``ecdf``        ECDFs of the settle step (converged cases) and the final error, per controller
                (or per ``by`` group).
``tornado``     one-at-a-time sweep: each parameter's range of the rate and of the median settle
                step across its values, sorted bars.

:func:`kinds_for` picks what fits a campaign; :func:`render` writes one kind to a PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.atomic import atomic_write_figure
from ..core.errors import BadInput
from .analysis import wilson
from .labelled import cases_dataset, grid_axes, scalar_columns

KINDS = ("history", "sensitivity", "scatter", "histories", "convergence")

#: at most this many cases are drawn in the ``histories`` figure
MAX_TRACES = 200


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported when a figure is drawn)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def sampled_params(spec: dict) -> list[str]:
    """The params a campaign draws at random (their dist neither ``fixed`` nor ``same_as``)."""
    return [k for k, d in spec["params"].items() if d["dist"] not in ("fixed", "same_as")]


def _paper_kinds_for(c) -> list[str]:
    """The paper's figure kinds that fit campaign ``c`` (:func:`kinds_for` adds ``heatmap``)."""
    spec = c.spec
    hist = spec["histories"] == "all"
    if spec.get("sweep"):
        return ["sensitivity"]
    conv = ["convergence"] if spec.get("stopping") else []
    if sampled_params(spec) or spec["commands"]["rule"] != "fixed":
        return ["scatter"] + (["histories"] if hist else []) + conv
    return (["history"] if hist else ["scatter"]) + conv


def _need_histories(c, kind):
    if c.spec["histories"] != "all":
        raise BadInput("kind", kind, "a figure without histories (this campaign kept none: "
                       "rerun with --histories all)")


def history_figure(c, case_id: int | None = None):
    """Closed-loop history of one case (4 panels, like paper Figs. 3-4)."""
    _need_histories(c, "history")
    plt = pyplot()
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
    plt = pyplot()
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
    plt = pyplot()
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
        sampled = sampled_params(spec)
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
    plt = pyplot()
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
    plt = pyplot()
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


# --- labelled results: heatmap, ecdf, tornado (docs/studies.md §6) ----------------------------

#: at most this many groups (lines) in the ``ecdf`` figure
MAX_GROUPS = 20


def _by_list(by) -> list[str] | None:
    """``"A,B"`` or a list -> ``["A", "B"]``; None stays None."""
    if by is None:
        return None
    items = by.split(",") if isinstance(by, str) else list(by)
    return [str(x).strip() for x in items if str(x).strip()]


def _label(v) -> str:
    return f"{v:g}" if isinstance(v, float | np.floating) else str(v)


def kinds_for(c) -> list[str]:
    """The figure kinds that fit campaign ``c`` (a :class:`campaigns.api.Campaign`): the paper's
    (:func:`_paper_kinds_for`), plus ``heatmap`` for a grid with two axes."""
    kinds = _paper_kinds_for(c)
    axes = grid_axes(c.spec)
    if axes and len(axes) == 2:
        kinds.append("heatmap")
    return kinds


def rate_map(c, by=None):
    """The convergence rate per cell of a grid campaign, over two of its axes.

    Parameters
    ----------
    c : Campaign or any object with ``.cases`` and ``.spec``
    by : list of two str, optional
        The axes to map (rows, columns) [default: the grid's two axes]. A grid with more axes
        needs them; the rate then pools the other axes (and the draws): the mean of
        ``converged`` over them.

    Returns
    -------
    (rate, n) : two xarray.DataArray with dims ``by``
        The rate (NaN where a cell has no case yet) and the number of cases per cell.

    Raises
    ------
    BadInput
        ``--kind`` for a campaign without a grid or a 1-axis grid; ``--by`` naming no two axes.
    """
    axes = grid_axes(c.spec)
    if not axes:
        raise BadInput("--kind", "heatmap", "heatmap only for a grid campaign (a spec with "
                       "[grid] of two axes, or more with --by)")
    names = [a["name"] for a in axes]
    if len(names) < 2:
        raise BadInput("--kind", "heatmap", f"a grid with at least two axes (this one has "
                       f"{names[0]}: use --kind ecdf or results summary --by {names[0]})")
    if by is None:
        if len(names) != 2:
            raise BadInput("--by", None, "two of the grid axes to map (the others are "
                           "averaged over): " + ", ".join(names))
        by = names
    by = list(by)
    if len(by) != 2 or len(set(by)) != 2 or not set(by) <= set(names):
        raise BadInput("--by", ",".join(by), "two of the grid axes: " + ", ".join(names))
    conv = cases_dataset(c.cases, c.spec, variables=["converged"])["converged"]
    other = [d for d in conv.dims if d not in by]
    rate = conv.mean(other).transpose(*by)
    n = conv.notnull().sum(other).transpose(*by)
    return rate, n


def heatmap_figure(c, by=None):
    """Convergence rate per cell of a 2-D grid (two axes of a larger one: ``by``)."""
    plt = pyplot()
    rate, n = rate_map(c, by)
    ydim, xdim = rate.dims
    fig, ax = plt.subplots(figsize=(1.2 + 0.9 * max(rate.shape[1], 4),
                                    1.2 + 0.7 * max(rate.shape[0], 4)), constrained_layout=True)
    im = ax.imshow(rate.values.astype(float), origin="lower", vmin=0.0, vmax=1.0,
                   cmap="viridis", aspect="auto")
    ax.set_xticks(range(rate.shape[1]), [_label(v) for v in rate[xdim].values.tolist()])
    ax.set_yticks(range(rate.shape[0]), [_label(v) for v in rate[ydim].values.tolist()])
    ax.set_xlabel(xdim)
    ax.set_ylabel(ydim)
    if rate.size <= 400:
        for (i, j), r in np.ndenumerate(rate.values.astype(float)):
            if np.isfinite(r):
                ax.text(j, i, f"{r:.2f}", ha="center", va="center", fontsize=8,
                        color="k" if r > 0.6 else "w")
    fig.colorbar(im, ax=ax, label="convergence rate")
    names = [a["name"] for a in c.spec["grid"]["axes"]]
    pooled = [d for d in names if d not in (ydim, xdim)]
    per = int(n.max()) if n.size else 0
    ax.set_title(f"{c.spec['name']}: rate per cell, {per} cases each"
                 + (f" (pooled over {', '.join(pooled)})" if pooled else ""))
    return fig


def _groups(cases, by, what: str):
    """[(label, sub-table)] of the cases grouped by the scalar columns ``by`` (sorted)."""
    allowed = scalar_columns(cases)
    for col in by:
        if col not in allowed:
            raise BadInput("--by", col, "comma-separated scalar case columns: "
                           + ", ".join(allowed))
    groups = list(cases.groupby(by, sort=True, dropna=False))
    if len(groups) > MAX_GROUPS:
        raise BadInput("--by", ",".join(by), f"columns with at most {MAX_GROUPS} groups for "
                       f"{what} (these make {len(groups)})")
    out = []
    for key, sub in groups:
        key = key if isinstance(key, tuple) else (key,)
        if by == ["controller"]:
            label = _label(key[0])
        else:
            label = ", ".join(f"{b}={_label(v)}" for b, v in zip(by, key, strict=True))
        out.append((label, sub))
    return out


def ecdf_figure(c, by=None):
    """ECDFs of the settle step (converged cases) and the final |error| (cases with a finite
    one), one line per controller (or per group of the columns ``by``)."""
    plt = pyplot()
    by = ["controller"] if by is None else list(by)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    positive = True
    for j, (label, sub) in enumerate(_groups(c.cases, by, "an ecdf")):
        color = f"C{j % 10}"
        conv = sub["converged"].to_numpy(bool)
        settle = sub.loc[conv, "settle_step"].to_numpy(float)
        if settle.size:
            ax0.ecdf(settle, color=color, label=f"{label} ({settle.size} converged)")
        err = sub["final_abs_error_N"].to_numpy(float)
        err = err[np.isfinite(err)]
        if err.size:
            ax1.ecdf(err, color=color, label=f"{label} ({err.size})")
            positive = positive and bool(np.all(err > 0))
    ax0.set_xlabel("settle step (stays in the band from it to the end)")
    ax0.set_ylabel("fraction of cases")
    ax0.set_title("settle step, converged cases")
    ax1.set_xlabel("final |thrust - command| [N]")
    ax1.set_title("final error, cases with a finite one")
    if positive and ax1.lines:
        ax1.set_xscale("log")
    for ax in (ax0, ax1):
        if ax.lines:
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{c.spec['name']}: ECDFs by {', '.join(by)}")
    return fig


def tornado_table(cases):
    """Per swept parameter of a one-at-a-time sweep, the range across its values of the rate
    and of the median settle step (converged cases).

    Parameters
    ----------
    cases : DataFrame
        A sweep's case table (columns ``varied``, ``varied_value``, ``converged``,
        ``settle_step``).

    Returns
    -------
    DataFrame
        Indexed by parameter (sweep order), columns ``n_values``, and for ``m`` in ``rate``,
        ``settle``: ``{m}_lo, {m}_hi`` (min and max over the values), ``{m}_lo_at, {m}_hi_at``
        (the first value, in increasing order, reaching them), ``{m}_range`` (hi - lo; NaN where
        no value has a converged case, for ``settle``).
    """
    import pandas as pd

    rows = {}
    for name in dict.fromkeys(cases["varied"]):
        sub = cases[cases["varied"] == name]
        rate = sub.groupby("varied_value", sort=True)["converged"].mean()
        settle = (sub[sub["converged"].to_numpy(bool)]
                  .groupby("varied_value", sort=True)["settle_step"].median()
                  .reindex(rate.index))
        row = {"n_values": int(len(rate))}
        for m, per in (("rate", rate.astype(float)), ("settle", settle.astype(float))):
            ok = per.notna().any()
            row[f"{m}_lo"] = float(per.min()) if ok else np.nan
            row[f"{m}_hi"] = float(per.max()) if ok else np.nan
            row[f"{m}_lo_at"] = float(per.idxmin()) if ok else np.nan
            row[f"{m}_hi_at"] = float(per.idxmax()) if ok else np.nan
            row[f"{m}_range"] = row[f"{m}_hi"] - row[f"{m}_lo"]
        rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index")


def tornado_figure(c, by=None):
    """Tornado plot of a one-at-a-time sweep: per parameter a bar from the least to the largest
    rate (left) and median settle step (right) across its values, the widest on top."""
    if by is not None:
        raise BadInput("--by", ",".join(by), "only with --kind heatmap or ecdf")
    cases = c.cases
    if not c.spec.get("sweep") or "varied" not in cases or "varied_value" not in cases:
        raise BadInput("--kind", "tornado", "tornado only for a one-at-a-time sweep (a spec "
                       "with [sweep]: case columns varied, varied_value)")
    plt = pyplot()
    table = tornado_table(cases)
    fig, axes = plt.subplots(1, 2, figsize=(11, 1.5 + 0.6 * len(table)), constrained_layout=True)
    for ax, m, title in ((axes[0], "rate", "convergence rate"),
                         (axes[1], "settle", "median settle step, converged cases")):
        t = table.sort_values(f"{m}_range", ascending=True, kind="stable", na_position="first")
        y = np.arange(len(t))
        ax.barh(y, t[f"{m}_range"].fillna(0.0), left=t[f"{m}_lo"].fillna(0.0), height=0.6,
                color="C0", alpha=0.7)
        ax.plot(t[f"{m}_lo"], y, "|", color="k", ms=14)
        ax.plot(t[f"{m}_hi"], y, "|", color="k", ms=14)
        for yi, row in zip(y, t.itertuples(), strict=True):
            lo, hi = getattr(row, f"{m}_lo"), getattr(row, f"{m}_hi")
            if np.isfinite(lo):
                ax.annotate(f"{getattr(row, f'{m}_lo_at'):g}", (lo, yi), xytext=(-4, 6),
                            textcoords="offset points", ha="right", fontsize=7)
                ax.annotate(f"{getattr(row, f'{m}_hi_at'):g}", (hi, yi), xytext=(4, 6),
                            textcoords="offset points", ha="left", fontsize=7)
        ax.set_yticks(y, list(t.index))
        ax.set_ylim(-0.8, len(t) - 0.2)
        ax.set_xlabel("min to max over the parameter's values")
        ax.set_title(title)
    axes[0].set_xlim(-0.1, 1.1)
    axes[1].set_xlim(left=0.0)               # settle steps are >= 0
    fig.suptitle(f"{c.spec['name']}: one parameter at a time (labels: the value at each end)")
    return fig


#: the kinds of this section: kind -> figure function of (campaign, by=...)
LABELLED_KINDS = {"heatmap": heatmap_figure, "ecdf": ecdf_figure, "tornado": tornado_figure}
KINDS = KINDS + tuple(LABELLED_KINDS)


def render(c, kind: str, path, case_id: int | None = None, by=None) -> Path:
    """Draw figure ``kind`` of campaign ``c`` into the PNG ``path`` (``by``: the columns of
    ``heatmap`` and ``ecdf``, a list or ``"A,B"``)."""
    if kind not in KINDS:
        raise BadInput("--kind", kind, "one of auto, " + ", ".join(KINDS))
    if kind == "sensitivity" and not c.spec.get("sweep"):
        raise BadInput("--kind", kind, "sensitivity only for a campaign with a [sweep]")
    if c.cases.empty:
        raise BadInput("DIR", str(c.root), "a campaign with at least one finished chunk")
    if kind in LABELLED_KINDS:  # docs/studies.md §6
        return atomic_write_figure(LABELLED_KINDS[kind](c, by=_by_list(by)), path)
    if by is not None:
        raise BadInput("--by", by, "only with --kind heatmap or ecdf")
    fig = {"history": lambda: history_figure(c, case_id),
           "sensitivity": lambda: sensitivity_figure(c),
           "scatter": lambda: scatter_figure(c),
           "histories": lambda: histories_figure(c),
           "convergence": lambda: convergence_figure(c)}[kind]()
    return atomic_write_figure(fig, path)


def tune_figure(history, path) -> Path:
    """``sfrj tune``'s figure: the training objective against evaluations and against wall
    time [s], one line per method (its best so far, and each evaluation as a dot)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for method, g in history.groupby("method", sort=False):
        best = np.minimum.accumulate(g["objective"].to_numpy(float))
        for ax, x in zip(axes, ("evaluations", "wall_s"), strict=True):
            line, = ax.plot(g[x], best, label=method)
            ax.plot(g[x], g["objective"], ".", color=line.get_color(), alpha=0.35)
    axes[0].set_xlabel("evaluations (gradient: one per gradient)")
    axes[1].set_xlabel("wall time [s]")
    axes[0].set_ylabel("training objective (best so far)")
    axes[0].set_yscale("log")
    axes[0].legend()
    fig.tight_layout()
    return atomic_write_figure(fig, Path(path))
