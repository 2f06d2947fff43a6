"""The physics engine behind the campaigns: a chunk of case rows in, results out.

``run_chunk(spec, cases, keep_histories=...)`` turns the sampled case table into one batched
:class:`sfrj.loop.CaseInputs`, runs it in one compiled call per controller, and returns the
per-step thrust and command arrays (for the analysis), the engine's per-case columns and, when
asked, the long-format histories of product.md §5.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from sfrj import commands, loop
from sfrj.physics import params as P
from sfrj.physics import plant

from . import jaxcache
from .plant_inputs import equilibrium_model

jaxcache.enable()  # the persistent compilation cache, before the loop first compiles


class ChunkResult(NamedTuple):
    cases: pd.DataFrame
    thrust: np.ndarray  # [n_cases, n_steps] [N], NaN after burnout
    command: np.ndarray  # [n_cases, n_steps] [N]
    histories: pd.DataFrame | None


def table_hash() -> str:
    """SHA-256 of the shipped default table file (recorded in the manifest; ``resume`` refuses a
    campaign whose table changed)."""
    import hashlib

    from surrogate.table import default_table_path

    return "file-sha256:" + hashlib.sha256(default_table_path().read_bytes()).hexdigest()


def loop_config(spec: dict, controller: str) -> loop.LoopConfig:
    return loop.LoopConfig(n_steps=int(spec["steps"]), dt=float(spec.get("dt_s", 0.05))
                           ).with_controller(controller)


def case_inputs(spec: dict, cases: pd.DataFrame) -> loop.CaseInputs:
    """The batched loop inputs of a case table (one row per case)."""
    n_steps = int(spec["steps"])
    cmd = np.stack([commands.piecewise(c, s, n_steps)
                    for c, s in zip(cases["commands_N"], cases["segment_steps"], strict=True)])
    return loop.make_cases(
        command=cmd, altitude=cases["altitude_m"].to_numpy(float),
        mach=float(spec.get("mach", P.MACH_0)), alpha=cases["alpha"].to_numpy(float),
        eta_c=cases["eta_c"].to_numpy(float), lam=cases["lam"].to_numpy(float),
        R_theta=cases["R_theta"].to_numpy(float), R_1=cases["R_1"].to_numpy(float),
        R_2=cases["R_2"].to_numpy(float), sigma_v=cases["sigma_v"].to_numpy(float),
        seed=cases["seed"].to_numpy(np.int64), case_id=cases["case_id"].to_numpy(np.int64),
    )


def builtin_inputs(n_cases: int, n_steps: int, name: str = "mc-alpha-eta"):
    """The loop inputs of the first ``n_cases`` cases of a built-in campaign (its sampling)."""
    from . import spec as specmod
    from .sampling import ENGINE_COLUMNS, sample_cases

    spec = specmod.load(name, {"cases": n_cases})
    table = sample_cases(spec, np.arange(n_cases))[list(ENGINE_COLUMNS)].reset_index(drop=True)
    spec = dict(spec, steps=int(n_steps))  # the command profile cut (or held) to n_steps
    return spec, table, case_inputs(spec, table)


@jax.jit
def _feasible_range(params, r_3_end, eq):
    """A case's reachable thrust range over the cowl travel *throughout the run*: the
    intersection of the ranges at the run's first and last port radius (the burn drifts thrust
    by ~2 %; a command is feasible only if reachable all along)."""
    r3 = jnp.stack([jnp.full_like(r_3_end, P.R3_INITIAL), r_3_end])
    lo = plant.solve(params, P.R0_MIN, r3, eq).thrust
    hi = plant.solve(params, P.R0_MAX, r3, eq).thrust
    return lo.max(axis=0), hi.min(axis=0)


def reachable_range(altitude_m, *, mach=P.MACH_0, equilibrium="table", duration_s=50.0):
    """Reachable thrust [N] at nominal alpha and eta_c over the cowl travel, throughout the first
    ``duration_s`` of the burn (the port radius after it estimated at the nominal cowl), for the
    mc-altitude-thrust command rule. Returns ``(F_min, F_max)`` arrays."""
    eq = equilibrium_model(equilibrium) if isinstance(equilibrium, str) else equilibrium
    h = np.atleast_1d(np.asarray(altitude_m, float))
    pr = P.make_params(altitude=h, mach=mach)
    rdot = plant.solve(pr, P.R0_NOMINAL, P.R3_INITIAL, eq).rdot
    r3_end = jnp.minimum(P.R3_INITIAL + rdot * duration_s, P.R3_MAX)
    lo, hi = _feasible_range(pr, r3_end, eq)
    return np.asarray(lo), np.asarray(hi)


def run_chunk(spec: dict, cases: pd.DataFrame, *, keep_histories: bool) -> ChunkResult:
    """Run a chunk of cases (rows as sampled by the campaign) in one compiled batch per
    controller; rows keep their order."""
    eq = equilibrium_model(spec.get("equilibrium", "table"))
    cases = cases.reset_index(drop=True)
    n, n_steps = len(cases), int(spec["steps"])
    thrust = np.empty((n, n_steps))
    command = np.empty((n, n_steps))
    extra = {k: np.empty(n, dt) for k, dt in [
        ("thrust_min_N", float), ("thrust_max_N", float), ("table_clamped_steps", np.int64),
        ("nonfinite", bool), ("burnout_step", np.int64), ("n_steps_run", np.int64),
        ("max_plant_residual", float)]}
    bounds_cols = {f"bound_{s}_{name}": np.empty(n) for s in ("lo", "hi")
                   for name in ("p_t4_Pa", "X_CO", "thrust_N")}
    hist_parts = []
    for ctrl, idx in cases.groupby("controller", sort=False).indices.items():
        sub = cases.iloc[idx]
        # pad by repeating the last row to loop.preferred_batch: at least loop.MIN_SHARD cases
        # (below it a case's numbers would depend on the batch size) and a multiple of the
        # device count, so that the loop is split over every device
        n_pad = loop.preferred_batch(len(sub)) - len(sub)
        padded = sub.iloc[np.r_[np.arange(len(sub)), np.full(n_pad, len(sub) - 1)]]
        ci = case_inputs(spec, padded)
        # loop.simulate, its executable from the store when a process compiled it before
        # (campaigns/jaxcache.py: no tracing, no lowering; the same executable, bitwise); only
        # a batch split over several devices is stored
        hist, summ = jaxcache.compiled(loop.simulate, (ci, loop_config(spec, ctrl), eq),
                                       static=(1,), store=loop.shard_count(len(padded)) > 1
                                       )(ci, eq)
        keep = slice(0, len(sub))
        hist, summ = jax.tree_util.tree_map(lambda a, k=keep: np.asarray(a)[k], (hist, summ))
        ci = jax.tree_util.tree_map(lambda a, k=keep: a[k], ci)
        th = hist.thrust
        thrust[idx], command[idx] = th, hist.command
        r3_end = jnp.asarray(hist.r_3[:, -1])
        lo, hi = _feasible_range(ci.params, r3_end, eq)
        extra["thrust_min_N"][idx] = np.asarray(lo)
        extra["thrust_max_N"][idx] = np.asarray(hi)
        extra["table_clamped_steps"][idx] = np.asarray(summ.table_clamped_steps)
        burn = np.asarray(summ.burnout_step)
        extra["burnout_step"][idx] = burn
        alive = ~hist.burnt
        finite = (np.isfinite(th) | ~alive) & np.isfinite(hist.u) & np.all(
            np.isfinite(hist.K), axis=-1)
        extra["nonfinite"][idx] = ~finite.all(axis=1)
        extra["n_steps_run"][idx] = alive.sum(axis=1)
        extra["max_plant_residual"][idx] = np.asarray(summ.max_residual)
        for j, name in enumerate(("p_t4_Pa", "X_CO", "thrust_N")):
            bounds_cols[f"bound_lo_{name}"][idx] = np.asarray(summ.bounds_lo)[:, j]
            bounds_cols[f"bound_hi_{name}"][idx] = np.asarray(summ.bounds_hi)[:, j]
        if keep_histories:
            hist_parts.append(_histories(sub["case_id"].to_numpy(np.int64), hist, spec))
    out = cases.copy()
    for k, v in {**extra, **bounds_cols}.items():
        out[k] = v
    hist_df = None
    if keep_histories:
        hist_df = pd.concat(hist_parts, ignore_index=True).sort_values(
            ["case_id", "k"], kind="stable", ignore_index=True)
    return ChunkResult(out, thrust, command, hist_df)


def _histories(case_ids: np.ndarray, h: loop.StepOut, spec: dict) -> pd.DataFrame:
    """Long format: one row per case and step (product.md §5 columns)."""
    n, k = h.thrust.shape
    dt = float(spec.get("dt_s", 0.05))
    cols = {
        "case_id": np.repeat(case_ids, k),
        "k": np.tile(np.arange(k, dtype=np.int64), n),
        "t_s": np.tile(np.arange(k) * dt, n),
        "command_N": h.command.ravel(), "thrust_N": h.thrust.ravel(), "u": h.u.ravel(),
        "r_0_m": h.r_0.ravel(), "r_3_m": h.r_3.ravel(), "p_t4_Pa": h.p_t4.ravel(),
        "X_CO": h.X_CO.ravel(), "phi_G": h.phi_G.ravel(),
        "gain_accepted": h.gain_accepted.ravel(), "z": h.z.ravel(),
        "dc_gain": h.dc_gain.ravel(), "table_clamped": h.clamped.ravel(),
    }
    for j in range(h.K.shape[-1]):
        cols[f"K_{j}"] = h.K[..., j].ravel()
    for i in range(h.Theta.shape[-2]):
        for j in range(h.Theta.shape[-1]):
            cols[f"Theta_{i}_{j}"] = h.Theta[..., i, j].ravel()
    return pd.DataFrame(cols)
