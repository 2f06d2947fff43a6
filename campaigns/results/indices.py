"""Global sensitivity of a campaign's outcome to its inputs (docs/studies.md §4).

:func:`sensitivity` takes a campaign (or a case table), one output column and a few input
columns, and returns one row per input: its index, the half-width of its 95 % confidence
interval where the method gives one, and its rank (1 = most influential). The statistics are
SALib's and SciPy's, called as their documentation shows; this module only chooses the rows and
the columns, checks the sizes, and reports what it dropped.

Methods
-------
``pawn``      SALib ``pawn.analyze``: the median over ``S`` conditioning slices of the
              Kolmogorov-Smirnov distance between the output's distribution in a slice of the
              input and its whole distribution (moment-free; any sample).
``delta``     SALib ``delta.analyze``: Borgonovo's moment-independent delta (``delta_raw``: the
              classical bootstrap over the rows as given) with its bias-reduced bootstrap
              interval, and the first-order Sobol' index estimated from the same given data.
``rbd_fast``  SALib ``rbd_fast.analyze``: the first-order index by random-balance-design FAST
              on the given data (``M = 10`` harmonics).
``sobol``     SALib ``sobol.analyze(problem, Y, calc_second_order=False)``: first-order and
              total indices of a Saltelli design (a campaign with ``sampling = "saltelli"``:
              its rows are SALib's ``sobol.sample`` order, row i = case id i).
``mcf``       Monte Carlo filtering of a boolean outcome: for each input, the two-sample
              Kolmogorov-Smirnov statistic and p-value (``scipy.stats.ks_2samp``) between its
              values in the cases where the outcome holds (e.g. converged) and where it fails.

Rows whose output (or an input) is not finite are left out of the given-data methods and counted;
``settle_step`` of a case that did not converge (``-1``, or a case that ended in the band without
holding it over its whole last window) and ``burnout_step`` of a case that did not burn out
(``-1``) count as missing.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write_figure
from ..core.errors import BadInput
from ..specs.fields import random_params, saltelli_problem
from .figures import pyplot

METHODS = ("pawn", "delta", "rbd_fast", "sobol", "mcf")

#: fewest usable rows per method, and why (docs/studies.md §4)
MIN_ROWS = {
    "pawn": 20,      # at least 2 slices of 10 rows (S = min(10, rows // 10))
    "delta": 20,     # SALib's classes hold at least 10 rows each, and it needs 2 of them
    "rbd_fast": 50,  # the bootstrap halves (25 rows) must exceed 2 M = 20 harmonics
    "mcf": 2,        # one row on each side of the split
    "sobol": 4,      # at least 2 base samples, plus what D + 2 rows each need
}

#: rbd_fast's number of harmonics (SALib's default)
RBD_M = 10

#: the headline index of each method, as the table calls it
INDEX_NAME = {
    "pawn": "PAWN median KS",
    "delta": "delta",
    "rbd_fast": "S1",
    "sobol": "ST",
    "mcf": "KS statistic",
}

#: outputs whose sentinel means "none": (missing where, reason)
_MISSING = {
    "settle_step": "settle_step of a case that did not converge",
    "burnout_step": "burnout_step of a case that did not burn out (-1)",
}

#: names SALib's delta refuses (it appends these to its own result keys)
_DELTA_FORBIDDEN = ("_raw", "_balanced", "_step", "_conf")


# --------------------------------------------------------------------------------- problems


def sobol_problem(spec: dict) -> dict:
    """The SALib problem of a Saltelli design: the design's own definition
    (:func:`campaigns.specs.fields.saltelli_problem`: the unit cube of the spec's random parameters,
    each column mapped by its law's quantile function)."""
    return saltelli_problem(spec)


def sobol_problem_for(names: list[str]) -> dict:
    """:func:`sobol_problem` from the parameter names themselves."""
    return {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}


def given_data_problem(X: np.ndarray, names: list[str]) -> dict:
    """The SALib problem of a given-data method: the inputs' observed min / max as bounds."""
    return {"num_vars": len(names), "names": list(names),
            "bounds": [[float(np.min(X[:, j])), float(np.max(X[:, j]))]
                       for j in range(len(names))]}


def pawn_slices(n_rows: int) -> int:
    """PAWN's number of slices for ``n_rows`` usable rows: SALib's default 10, fewer so that a
    slice holds at least 10 rows (``min(10, n_rows // 10)``, at least 2)."""
    return max(2, min(10, n_rows // 10))


# --------------------------------------------------------------------------------- columns


def _is_campaign(x) -> bool:
    return hasattr(x, "cases") and hasattr(x, "spec") and not isinstance(x, pd.DataFrame)


def _numeric_columns(df: pd.DataFrame) -> list[str]:
    return [c for c in df.columns
            if pd.api.types.is_bool_dtype(df[c]) or pd.api.types.is_numeric_dtype(df[c])]


def _column(df: pd.DataFrame, name: str, field: str) -> np.ndarray:
    """Column ``name`` as float (booleans as 0 / 1); BadInput naming ``field`` otherwise."""
    numeric = _numeric_columns(df)
    if name not in df.columns:
        raise BadInput(field, name, "a numeric or boolean case column: " + ", ".join(numeric))
    if name not in numeric:
        raise BadInput(field, name, f"a numeric or boolean case column (it holds "
                       f"{df[name].dtype}): " + ", ".join(numeric))
    return df[name].to_numpy(dtype=float, na_value=np.nan)


def _output(df: pd.DataFrame, name: str) -> tuple[np.ndarray, str | None]:
    """The output column as float, its missing cases NaN, and why they are missing."""
    y = _column(df, name, "--output").copy()
    if name == "settle_step":
        missing = y < 0
        if "converged" in df.columns:
            missing |= ~df["converged"].to_numpy(bool)
        y[missing] = np.nan
    elif name == "burnout_step":
        y[y < 0] = np.nan
    return y, _MISSING.get(name)


def _inputs(campaign_or_cases, df: pd.DataFrame, inputs, output: str) -> list[str]:
    if inputs is None:
        if not _is_campaign(campaign_or_cases):
            raise BadInput("--inputs", None, "input columns (a case table on its own does not "
                           "say which parameters were drawn)")

        names = random_params(campaign_or_cases.spec)
        if not names:
            raise BadInput("--inputs", "(default)", "numeric case columns: this campaign draws "
                           "no parameter at random; name them with --inputs a,b,...")
        return names
    if isinstance(inputs, str):
        inputs = [x.strip() for x in inputs.split(",") if x.strip()]
    names = [str(x) for x in inputs]
    if not names:
        raise BadInput("--inputs", "", "one or more numeric case columns, comma-separated")
    seen = set()
    for name in names:
        _column(df, name, "--inputs")
        if name == output:
            raise BadInput("--inputs", name, "columns other than --output")
        if name in seen:
            raise BadInput("--inputs", name, "distinct columns (named twice)")
        seen.add(name)
    return names


# --------------------------------------------------------------------------------- SALib calls


def _call(fn, *args, seed: int, **kw):
    """``fn(*args, seed=seed, **kw)`` with NumPy's global generator seeded with ``seed`` and
    restored afterwards, and SALib's warnings recorded (returned) instead of shown.

    SALib's ``delta`` draws from the global generator, seeding it only for a non-zero seed, and
    ``sobol`` draws from it for seed 0: seeding it here makes every seed reproducible and leaves
    a non-zero seed's numbers bitwise those of a direct call."""
    state = np.random.get_state()
    fmt = warnings.formatwarning  # delta replaces it for the whole process
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            np.random.seed(seed)
            out = fn(*args, seed=seed, **kw)
    finally:
        warnings.formatwarning = fmt
        np.random.set_state(state)
    return out, [str(w.message).strip() for w in caught]


def _rank(index: np.ndarray) -> np.ndarray:
    """1 = largest index; ties share the best rank; NaN last."""
    return pd.Series(index).rank(ascending=False, method="min",
                                 na_option="bottom").to_numpy(np.int64)


def _pawn(X, y, names, seed):
    from SALib.analyze import pawn

    S = pawn_slices(len(y))
    r, notes = _call(pawn.analyze, given_data_problem(X, names), X, y, S=S, seed=seed)
    cols = {"index": r["median"], "conf": np.full(len(names), np.nan),
            "minimum": r["minimum"], "maximum": r["maximum"], "CV": r["CV"]}
    return cols, notes, {"slices": S}


def _delta(X, y, names, seed):
    from SALib.analyze import delta

    safe = names if not any(n.endswith(_DELTA_FORBIDDEN) for n in names) else \
        [f"input{j}" for j in range(len(names))]
    r, notes = _call(delta.analyze, given_data_problem(X, safe), X, y, seed=seed)
    # SALib's own notes, less two: its step mode compares x <= 0 with x > 0 (meaningless
    # here, and noted for every input), and the raw-vs-balanced note repeats its warning
    salib_notes = [re.sub(r"(Step: too few samples|Raw delta differs from balanced)[^;]*;\s*",
                          "", n).strip() for n in r.get("notes", [])]
    notes += [f"{name}: {n}" for name, n in zip(names, salib_notes, strict=False) if n]
    cols = {"index": r["delta_raw"], "conf": r["delta_raw_conf"],
            "S1": r["S1"], "S1_conf": r["S1_conf"],
            "delta_balanced": r["delta_balanced"],
            "delta_balanced_conf": r["delta_balanced_conf"]}
    return cols, notes, {}


def _rbd_fast(X, y, names, seed):
    from SALib.analyze import rbd_fast

    r, notes = _call(rbd_fast.analyze, given_data_problem(X, names), X, y, M=RBD_M, seed=seed)
    return ({"index": np.asarray(r["S1"], float), "conf": np.asarray(r["S1_conf"], float)},
            notes, {"harmonics": RBD_M})


def _sobol(y, problem, seed):
    from SALib.analyze import sobol

    r, notes = _call(sobol.analyze, problem, y, calc_second_order=False, seed=seed)
    return ({"index": r["ST"], "conf": r["ST_conf"], "S1": r["S1"], "S1_conf": r["S1_conf"]},
            notes, {"base_samples": len(y) // (problem["num_vars"] + 2)})


def _mcf(X, y, names):
    from scipy.stats import ks_2samp

    ok = y > 0.5
    stat, p, med_t, med_f = [], [], [], []
    for j in range(len(names)):
        res = ks_2samp(X[ok, j], X[~ok, j])
        stat.append(float(res.statistic))
        p.append(float(res.pvalue))
        med_t.append(float(np.median(X[ok, j])))
        med_f.append(float(np.median(X[~ok, j])))
    p = np.array(p)
    cols = {"index": np.array(stat), "conf": np.full(len(names), np.nan), "pvalue": p,
            # Bonferroni at 5 % over the inputs tested
            "separates": p < 0.05 / len(names),
            "median_true": np.array(med_t), "median_false": np.array(med_f)}
    return cols, [], {"n_true": int(ok.sum()), "n_false": int((~ok).sum())}


# --------------------------------------------------------------------------------- the analysis


def sensitivity(campaign_or_cases, output: str, method: str | None = None, inputs=None,
                seed: int = 0, *, sampling: str | None = None) -> pd.DataFrame:
    """Global sensitivity of one case column to the inputs (docs/studies.md §4).

    Parameters
    ----------
    campaign_or_cases : Campaign or pandas.DataFrame
        A :class:`campaigns.api.Campaign` (its case table and spec), or a case table.
    output : str
        A numeric or boolean case column: ``settle_step``, ``final_abs_error_N``,
        ``max_abs_error_late_N``, ``converged``, ...
    method : {"pawn", "delta", "rbd_fast", "sobol", "mcf"}, optional
        Default ``"mcf"`` for a boolean output, ``"pawn"`` otherwise.
    inputs : list of str or str, optional
        Numeric case columns [default: the parameters the campaign draws at random,
        ``campaigns.specs.fields.random_params(spec)``; required for a bare case table].
    seed : int
        Seed of the bootstrap intervals (NumPy's global generator is restored afterwards).
    sampling : str, optional
        The design of a bare case table (``"saltelli"`` allows ``method="sobol"``: rows in
        SALib's ``sobol.sample(problem, N, calc_second_order=False)`` order, sorted by
        ``case_id`` when present); a campaign's comes from its spec.

    Returns
    -------
    pandas.DataFrame
        One row per input, by rank: ``input, index, conf`` (half-width of the 95 % interval;
        NaN where the method gives none), ``rank``, then the method's own columns (pawn:
        ``minimum, maximum, CV`` over the slices; delta: ``S1, S1_conf, delta_balanced,
        delta_balanced_conf``; sobol: ``S1, S1_conf`` (``index`` is ST); mcf: ``pvalue,
        separates, median_true, median_false``). ``.attrs`` holds ``method, output, index_name,
        inputs, rows, used, dropped, dropped_reason, seed, notes`` and the method's sizes
        (``slices``, ``harmonics``, ``base_samples``, ``n_true, n_false``).

    Raises
    ------
    BadInput
        An unknown method; an unknown or non-numeric output or input column; an output with no
        variance or too few usable rows (:data:`MIN_ROWS`); ``sobol`` without a Saltelli
        design, ``mcf`` with a non-boolean output.
    """
    if method is not None and method not in METHODS:
        raise BadInput("--method", method, "one of " + ", ".join(METHODS))
    seed = _seed(seed)
    campaign = campaign_or_cases if _is_campaign(campaign_or_cases) else None
    df = campaign.cases if campaign is not None else campaign_or_cases
    if not isinstance(df, pd.DataFrame):
        raise BadInput("campaign_or_cases", type(df).__name__, "a Campaign or a DataFrame")
    y, missing_reason = _output(df, output)
    boolean = pd.api.types.is_bool_dtype(df[output])
    method = method or ("mcf" if boolean else "pawn")
    if method == "mcf" and not boolean:
        raise BadInput("--output", output, "a boolean case column for --method mcf (converged, "
                       "feasible, ...): Monte Carlo filtering splits the cases by it")
    if campaign is not None:
        sampling = campaign.spec.get("sampling", "random")
    if method == "sobol":
        names, X, y = _sobol_rows(campaign, df, y, inputs, output, sampling, missing_reason)
        dropped, reason = 0, None
    else:
        names = _inputs(campaign_or_cases, df, inputs, output)
        X = np.column_stack([_column(df, n, "--inputs") for n in names])
        keep = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
        dropped = int((~keep).sum())
        reason = None
        if dropped:
            parts = []
            if (~np.isfinite(y)).any():
                parts.append(missing_reason or f"non-finite {output}")
            if (~np.all(np.isfinite(X), axis=1)).any():
                parts.append("a non-finite input")
            reason = "; ".join(parts)
        X, y = X[keep], y[keep]
        need = MIN_ROWS[method]
        if len(y) < need:
            raise BadInput("--output", output, f"at least {need} usable rows for --method "
                           f"{method} ({len(y)} of {len(df)} usable"
                           + (f"; {dropped} dropped: {reason}" if dropped else "") + ")")
    if len(y) == 0 or np.ptp(y) == 0:
        value = "n/a" if len(y) == 0 else f"{y[0]:g}"
        raise BadInput("--output", output, f"an output that varies across the usable rows "
                       f"(all {len(y)} are {value}: nothing to attribute)")
    for j, name in enumerate(names):
        if method != "sobol" and np.ptp(X[:, j]) == 0:
            raise BadInput("--inputs", name, f"inputs that vary across the usable rows (all "
                           f"{len(y)} are {X[0, j]:g})")
    if method == "pawn":
        cols, notes, extra = _pawn(X, y, names, seed)
    elif method == "delta":
        cols, notes, extra = _delta(X, y, names, seed)
    elif method == "rbd_fast":
        cols, notes, extra = _rbd_fast(X, y, names, seed)
    elif method == "sobol":
        cols, notes, extra = _sobol(y, sobol_problem_for(names), seed)
    else:
        cols, notes, extra = _mcf(X, y, names)
    out = pd.DataFrame({"input": names, "index": np.asarray(cols.pop("index"), float),
                        "conf": np.asarray(cols.pop("conf"), float)})
    out["rank"] = _rank(out["index"].to_numpy())
    for key, value in cols.items():
        out[key] = np.asarray(value)
    out = out.sort_values(["rank", "input"], kind="stable").reset_index(drop=True)
    out.attrs.update({
        "campaign": campaign.name if campaign is not None else None,
        "method": method, "output": output, "index_name": INDEX_NAME[method],
        "inputs": list(names), "rows": int(len(df)), "used": int(len(y)),
        "dropped": int(dropped), "dropped_reason": reason, "seed": seed,
        "notes": list(dict.fromkeys(notes)), **extra})
    return out


def _sobol_rows(campaign, df, y, inputs, output, sampling, missing_reason):
    """The names, inputs and outputs of a Saltelli design, every case in case-id order."""
    if sampling != "saltelli":
        which = (f"this campaign's sampling is {sampling!r}" if campaign is not None else
                 "a bare case table declares it with sampling=\"saltelli\"")
        raise BadInput("--method", "sobol", f"a campaign with sampling = \"saltelli\" (a "
                       f"Saltelli design; {which}): use pawn, delta or rbd_fast")
    if campaign is not None:
        names = sobol_problem(campaign.spec)["names"]
        if inputs is not None:
            given = [x.strip() for x in inputs.split(",")] if isinstance(inputs, str) \
                else [str(x) for x in inputs]
            if given != names:
                raise BadInput("--inputs", ",".join(given), "the design's parameters "
                               f"{','.join(names)} (sobol analyzes the design as sampled)")
        if not campaign.complete:
            raise BadInput("--method", "sobol", "a complete campaign (a Saltelli design needs "
                           "every case: sfrj campaign resume DIR)")
    else:
        if inputs is None:
            raise BadInput("--inputs", None, "the design's parameters, in the design's order")
        names = [x.strip() for x in inputs.split(",")] if isinstance(inputs, str) \
            else [str(x) for x in inputs]
    if not names:
        raise BadInput("--inputs", "(none)", "a design over at least one parameter")
    X = np.column_stack([_column(df, n, "--inputs") for n in names])
    if "case_id" in df.columns:
        order = np.argsort(df["case_id"].to_numpy(), kind="stable")
        ids = df["case_id"].to_numpy()[order]
        if not np.array_equal(ids, np.arange(len(df))):
            raise BadInput("--method", "sobol", "every case of the design, ids 0..n-1 once")
        X, y = X[order], y[order]
    D = len(names)
    if len(y) % (D + 2) or len(y) // (D + 2) < 2:
        raise BadInput("--method", "sobol", f"a Saltelli design of N (D + 2) rows, N >= 2, "
                       f"D = {D} ({len(y)} rows)")
    bad = ~np.isfinite(y)
    if bad.any():
        raise BadInput("--output", output, f"an output defined in every case for --method "
                       f"sobol ({int(bad.sum())} of {len(y)} have none: "
                       f"{missing_reason or 'non-finite'}); e.g. converged")
    return names, X, y


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or \
            not 0 <= int(seed) < 2**32:
        raise BadInput("--seed", seed, "an integer in [0, 2**32)")
    return int(seed)


# --------------------------------------------------------------------------------- output


def to_json(result: pd.DataFrame) -> dict:
    """The result as one JSON-able object: the ``attrs``, then ``results`` (one dict per input,
    NaN as None)."""
    rows = []
    for rec in result.to_dict(orient="records"):
        rows.append({k: _plain(v) for k, v in rec.items()})
    return {**{k: _plain(v) for k, v in result.attrs.items()}, "results": rows}


def _plain(v):
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def format_table(result: pd.DataFrame) -> str:
    """The result as printed by ``sfrj results sensitivity``: a header line, then the table."""
    a = result.attrs
    who = f"{a['campaign']}: " if a.get("campaign") else ""
    sizes = {"slices": "slices", "harmonics": "harmonics", "base_samples": "base samples"}
    size = ", ".join(f"{a[k]} {v}" for k, v in sizes.items() if k in a)
    head = (f"{who}{a['method']} sensitivity of {a['output']} (index: {a['index_name']}"
            + (f", {size}" if size else "") + f"); {a['used']} of {a['rows']} rows used")
    if a["dropped"]:
        head += f" ({a['dropped']} dropped: {a['dropped_reason']})"
    if "n_true" in a:
        head += f"; {a['output']} true in {a['n_true']}, false in {a['n_false']}"
    show = result.copy()
    if show["conf"].isna().all():
        show = show.drop(columns="conf")
    with pd.option_context("display.max_columns", None, "display.width", 200,
                           "display.float_format", "{:.4g}".format):
        table = show.to_string(index=False)
    lines = [head, table]
    lines += [f"note: {n}" for n in a.get("notes", [])]
    return "\n".join(lines)


def figure(result: pd.DataFrame):
    """A bar chart of the index per input, by rank, with the 95 % interval where there is one
    (matplotlib, Agg; the house style of :mod:`campaigns.results.figures`)."""
    plt = pyplot()
    a = result.attrs
    n = len(result)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.0 + 0.9 * n), 4.2), constrained_layout=True)
    x = np.arange(n, dtype=float)
    conf = result["conf"].to_numpy(float)
    yerr = None if np.isnan(conf).all() else np.nan_to_num(conf)
    pair = a["method"] in ("sobol", "delta") and "S1" in result
    w = 0.4 if pair else 0.7
    ax.bar(x - (w / 2 if pair else 0.0), result["index"].to_numpy(float), width=w, yerr=yerr,
           capsize=4, color="C0", label=a["index_name"])
    if pair:  # the first-order index beside the headline one
        ax.bar(x + w / 2, result["S1"].to_numpy(float), width=w,
               yerr=np.nan_to_num(result["S1_conf"].to_numpy(float)), capsize=4, color="C1",
               label="S1")
    if a["method"] == "mcf":
        for xi, (v, p) in enumerate(zip(result["index"], result["pvalue"], strict=True)):
            ax.annotate(f"p = {p:.2g}", (xi, v), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, result["input"].tolist())
    ax.set_ylabel("index" if pair else a["index_name"])
    ax.axhline(0.0, color="k", lw=0.8)
    ax.legend(fontsize=8, loc="best")
    who = f"{a['campaign']}: " if a.get("campaign") else ""
    dropped = f", {a['dropped']} dropped" if a["dropped"] else ""
    ax.set_title(f"{who}{a['method']} sensitivity of {a['output']}\n"
                 f"{a['used']} of {a['rows']} rows used{dropped}", fontsize=10)
    return fig


def write_plot(result: pd.DataFrame, path) -> str:
    """Draw :func:`figure` into the PNG ``path`` (written atomically); returns the path."""
    from pathlib import Path

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise BadInput("--plot", str(path), "a .png file name")
    fig = figure(result)
    atomic_write_figure(fig, path)
    return str(path)
