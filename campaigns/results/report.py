"""A campaign's report (``sfrj report DIR``, docs/contracts.md §2): one self-contained HTML file.

The file holds, in this order: the summary (every number of ``sfrj results summary --json``,
i.e. :func:`campaigns.results.analysis.summarize` plus the reader's ``complete``,
``cases_planned``, ...), the rates with their 95 % intervals, histograms of the case metrics, the
failure map (two of the random inputs, coloured by converged), the convergence of the rate with
the number of cases, and the manifest (the spec as JSON, seeds, hashes, versions, git revision).

Self-contained: the figures are PNGs embedded as ``data:image/png;base64`` URIs, the style is
inline; nothing is fetched. Every number of the summary stands in an element with a
``data-key`` (its path in the summary dict: ``rate``, ``ci95.0``, ``statuses.converged``) and a
``data-value`` (the value as ``results summary --json`` prints it: Python's shortest round-trip
repr, ``null`` for none), so a reader (or a test) can compare them digit for digit.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path

import numpy as np

from ..core.atomic import atomic_write_text, json_default
from .analysis import wilson
from .figures import convergence_figure, pyplot, sampled_params

#: the case columns drawn as histograms, where present (settle_step over converged cases only)
HIST_COLUMNS = ("settle_step", "iae_rel_s", "overshoot", "iae_N_s", "actuator_travel_mm")

#: what each histogram's x axis says
_LABELS = {"settle_step": "settle step (converged cases)",
           "iae_rel_s": "relative IAE [s]",
           "overshoot": "overshoot (fraction of the command)",
           "iae_N_s": "IAE [N s]",
           "actuator_travel_mm": "actuator travel [mm]"}

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 60em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
td.num { font-family: monospace; text-align: right; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
figure { margin: 1em 0; } img { max-width: 100%; }
p.note { color: #666; font-style: italic; }
"""


def _value(x) -> str:
    """A summary value as ``results summary --json`` prints it (json.dumps: floats as repr)."""
    return json.dumps(x, default=json_default)


def flatten(obj, prefix: str = "") -> dict:
    """The leaves of a summary dict by their dotted path (lists by index):
    ``{"rate": 1.0, "ci95.0": 0.67..., "statuses.converged": 8, ...}``."""
    out = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            out.update(flatten(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = obj
    return out


def _cell(key: str, x) -> str:
    """One summary value as a table cell: data-key, data-value (its JSON) and the same text."""
    text = "n/a" if x is None else (x if isinstance(x, str) else _value(x))
    cls = "" if isinstance(x, str) else ' class="num"'
    return (f'<td{cls} data-key="{html.escape(key)}" data-value="{html.escape(_value(x))}">'
            f"{html.escape(text)}</td>")


def _png(fig) -> str:
    """The figure as a base64 PNG data URI (closed afterwards)."""
    plt = pyplot()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=100)
    finally:
        plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(name: str, fig, caption: str) -> str:
    return (f'<figure data-figure="{html.escape(name)}"><img alt="{html.escape(caption)}" '
            f'src="{_png(fig)}"><figcaption>{html.escape(caption)}</figcaption></figure>')


def _note(text: str, name: str | None = None) -> str:
    attr = f' data-skipped="{html.escape(name)}"' if name else ""
    return f'<p class="note"{attr}>{html.escape(text)}</p>'


def histogram_figure(cases, col: str):
    """A histogram of case column ``col`` (finite values; ``settle_step``: converged cases),
    converged and not stacked; None where no case has a finite value."""
    conv = cases["converged"].to_numpy(bool)
    x = cases[col].to_numpy(float)
    keep = np.isfinite(x) & (conv if col == "settle_step" else True)
    if not keep.any():
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2), constrained_layout=True)
    groups = [(x[keep & conv], "C2", f"converged ({int((keep & conv).sum())})")]
    if col != "settle_step":
        groups.append((x[keep & ~conv], "C3", f"not converged ({int((keep & ~conv).sum())})"))
    data = [g[0] for g in groups]
    lo, hi = float(np.min(x[keep])), float(np.max(x[keep]))
    bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 21)
    ax.hist(data, bins=bins, stacked=True, color=[g[1] for g in groups],
            label=[g[2] for g in groups])
    ax.set_xlabel(_LABELS.get(col, col))
    ax.set_ylabel("cases")
    ax.legend(fontsize=8)
    ax.set_title(f"{col}: median {np.median(x[keep]):.4g} over {int(keep.sum())} cases")
    return fig


def failure_map_figure(c, xs):
    """Converged / not over two random inputs ``xs`` of campaign ``c`` (the commands outside
    the reachable range circled), like :func:`campaigns.results.figures.scatter_figure`."""
    plt = pyplot()
    cases = c.cases
    ok = cases["converged"].to_numpy(bool)
    feas = cases["feasible"].to_numpy(bool)
    x, y = cases[xs[0]].to_numpy(float), cases[xs[1]].to_numpy(float)
    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    ax.scatter(x[ok], y[ok], s=16, c="C2", label=f"converged ({ok.sum()})")
    ax.scatter(x[~ok], y[~ok], s=26, c="C3", marker="x", label=f"not converged ({(~ok).sum()})")
    if (~feas).any():
        ax.scatter(x[~feas], y[~feas], s=90, facecolors="none", edgecolors="k", lw=1.0,
                   label=f"command outside the reachable range ({(~feas).sum()})")
    ax.set_xlabel(xs[0])
    ax.set_ylabel(xs[1])
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{c.name}: {ok.sum()}/{ok.size} converged over {xs[0]}, {xs[1]}")
    return fig


def random_inputs(c) -> list[str]:
    """The random inputs of campaign ``c`` that are numeric case columns (alpha, eta_c first)."""
    sampled = [p for p in sampled_params(c.spec) if p in c.cases
               and np.issubdtype(c.cases[p].dtype, np.number)]
    first = [p for p in ("alpha", "eta_c") if p in sampled]
    return first + [p for p in sampled if p not in first]


def _summary_section(s: dict) -> str:
    rows = "".join(f"<tr><th>{html.escape(k)}</th>{_cell(k, v)}</tr>"
                   for k, v in flatten(s).items())
    return f'<h2 id="summary">Summary</h2><table data-table="summary">{rows}</table>'


def _rates_section(s: dict) -> str:
    rows = []
    for label, k, n, rate, ci, how in (
            ("convergence rate", "converged", "cases", "rate", "ci95", "interval"),
            ("feasible rate", "converged_feasible", "feasible_cases", "rate_feasible",
             "ci95_feasible", "interval_feasible")):
        lo, hi = (s[ci] + [None, None])[:2]
        rows.append(f"<tr><th>{html.escape(label)}</th>{_cell(k, s[k])}{_cell(n, s[n])}"
                    f"{_cell(rate, s[rate])}{_cell(ci + '.0', lo)}{_cell(ci + '.1', hi)}"
                    f"{_cell(how, s.get(how, 'wilson'))}</tr>")
    head = ("<tr><th></th><th>converged</th><th>of cases</th><th>rate</th>"
            "<th>95 % low</th><th>95 % high</th><th>interval</th></tr>")
    return (f'<h2 id="rates">Rates with their 95 % intervals</h2>'
            f'<table data-table="rates">{head}{"".join(rows)}</table>')


def _running_band(conv: np.ndarray):
    n = np.arange(1, conv.size + 1)
    k = np.cumsum(conv)
    band = np.array([wilson(int(ki), int(ni)) for ki, ni in zip(k, n, strict=True)])
    return n, k, band


def _convergence_section(c) -> tuple[str, list[str]]:
    conv = c.cases["converged"].to_numpy(bool)
    n, k, band = _running_band(conv)
    last = (f"after {int(n[-1])} cases: rate {k[-1] / n[-1]!r}, 95 % Wilson "
            f"[{band[-1, 0]!r}, {band[-1, 1]!r}]")
    body = _figure("convergence", convergence_figure(c),
                   "running convergence rate over the first n cases (case-id order) with its "
                   "95 % Wilson band, and the band's half-width; " + last)
    return '<h2 id="convergence">Convergence with the number of cases</h2>' + body, \
        ["convergence"]


def _manifest_section(c) -> str:
    m = c.manifest
    spec = m.get("spec", {})
    seeds = {k: v for k, v in flatten(spec).items() if "seed" in k.split(".")[-1]}
    rows = [("campaign", m.get("campaign")), ("spec hash", m.get("spec_hash")),
            ("table hash", m.get("table_hash")), ("git revision", m.get("git_revision")),
            ("created", m.get("created")), ("updated", m.get("updated")),
            ("chunks done", f"{len(m.get('chunks_done', []))} of {m.get('n_chunks')}"),
            ("complete", m.get("complete")), ("runs", len(m.get("runs", [])))]
    rows += [(f"seed: {k}", v) for k, v in seeds.items()]
    if "seed" in c.cases and len(c.cases):
        per = np.unique(c.cases["seed"].to_numpy())
        rows.append(("case seeds", ", ".join(str(int(x)) for x in per[:20])
                     + (f", ... ({per.size} distinct)" if per.size > 20 else "")))
    keyed = {"spec hash": "spec_hash", "table hash": "table_hash",
             "git revision": "git_revision"}
    trs = "".join(
        f'<tr><th>{html.escape(k)}</th><td data-manifest="{html.escape(keyed.get(k, k))}">'
        f'{html.escape("n/a" if v is None else str(v))}</td></tr>' for k, v in rows)
    vers = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                   for k, v in (m.get("versions") or {}).items())
    spec_json = json.dumps(spec, indent=2, default=json_default)
    return (f'<h2 id="manifest">Manifest</h2><table data-table="manifest">{trs}</table>'
            f'<h3>Versions</h3><table data-table="versions">{vers}</table>'
            f'<h3>Spec (resolved)</h3><pre data-manifest="spec">{html.escape(spec_json)}</pre>')


def build_report(c) -> tuple[str, dict]:
    """The report of campaign ``c`` as HTML text, and what it holds: ``{figures: [names],
    skipped: {name: why}}``."""
    s = c.summary()
    figures, skipped, parts = [], {}, []
    parts.append(_summary_section(s))
    parts.append(_rates_section(s))
    cases = c.cases
    empty = not len(cases)

    parts.append('<h2 id="metrics">Case metrics</h2>')
    cols = [col for col in HIST_COLUMNS if col in cases]
    if empty or not cols:
        why = "no cases yet" if empty else "no metric columns in this campaign's cases"
        skipped["histograms"] = why
        parts.append(_note(f"No histograms: {why}.", "histograms"))
    for col in [] if empty else cols:
        fig = histogram_figure(cases, col)
        if fig is None:
            skipped[f"hist-{col}"] = "no finite value"
            parts.append(_note(f"{col}: no case has a finite value.", f"hist-{col}"))
            continue
        figures.append(f"hist-{col}")
        parts.append(_figure(f"hist-{col}", fig, f"histogram of {col}"))

    parts.append('<h2 id="failure-map">Failure map</h2>')
    xs = [] if empty else random_inputs(c)
    if len(xs) < 2:
        why = ("no cases yet" if empty else
               f"fewer than 2 random inputs ({', '.join(xs) or 'none'}): no map to draw")
        skipped["failure-map"] = why
        parts.append(_note(f"No failure map: {why}.", "failure-map"))
    else:
        figures.append("failure-map")
        more = f" (random inputs: {', '.join(xs)})" if len(xs) > 2 else ""
        parts.append(_figure("failure-map", failure_map_figure(c, xs[:2]),
                             f"converged or not over {xs[0]} and {xs[1]}{more}"))

    if empty:
        skipped["convergence"] = "no cases yet"
        parts.append('<h2 id="convergence">Convergence with the number of cases</h2>'
                     + _note("No convergence figure: no cases yet.", "convergence"))
    else:
        text, names = _convergence_section(c)
        figures += names
        parts.append(text)

    parts.append(_manifest_section(c))
    title = f"Campaign report: {c.name}"
    rate = s["rate"]
    lead = (f"{s['converged']}/{s['cases']} cases converged"
            + ("" if rate is None or math.isnan(rate) else f" (rate {rate!r})")
            + ("" if s.get("complete", True) else
               f"; INCOMPLETE: {s['cases']} of {s.get('cases_planned')} cases present"))
    doc = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>"
           f"<h1>{html.escape(title)}</h1><p>{html.escape(lead)}; results in "
           f"<code>{html.escape(str(c.root))}</code>.</p>"
           + "".join(parts) + "</body></html>\n")
    return doc, {"figures": figures, "skipped": skipped}


def write_report(c, path=None) -> tuple[Path, dict]:
    """Write the report of campaign ``c`` to ``path`` (default ``c.root / "report.html"``)
    atomically; returns the path and :func:`build_report`'s contents dict."""
    path = Path(path) if path is not None else c.root / "report.html"
    doc, info = build_report(c)
    atomic_write_text(path, doc, parents=True)
    return path, info
