"""The batched loop's slow twin: the same closed loop, case by case and step by step in Python.

Each step solves the plant for ONE case (a jitted :func:`sfrj.physics.plant.solve`, on whatever
equilibrium model is passed: direct Cantera for ``sfrj bench``), then runs the controller in
NumPy: the RLS recursion written out, and the DMAC gain from ``scipy.linalg.solve_discrete_are``
on the LQI augmentation with the acceptance test of docs/controller.md §5 (closed-loop spectral
radius < 1 from the eigenvalues instead of the SDA certificate). Nothing of
:mod:`sfrj.control`'s RLS, SDA, Hewer or law code is used, so an agreement with
:func:`sfrj.loop.simulate` checks those (tests/test_reference.py). The envelope bounds and the
excitation are inputs, shared with the batched loop (:func:`sfrj.loop.envelope_bounds`,
:func:`sfrj.loop.excitation`).

Supported controllers: ``dmac`` configs (any options; ``gain`` is ignored, the gain is always
SciPy's), ``pi``, the baselines of :mod:`sfrj.control.baselines` (``pi-raw``,
``pi-normalized``, ``pi-scheduled``, ``pi-table``: their laws written out here, the schedule and the
table interpolated with ``scipy.interpolate.RegularGridInterpolator`` on the config's grid, none of
:mod:`sfrj.control.baselines`'s code used) and ``dmac-incr`` configs (the incremental DMAC of
docs/controller.md §13: the RLS on increments, one forgetting factor or one per parameter,
written out here in NumPy; the gain of the increment model from SciPy as for ``dmac``; the
velocity-form law), with ``output_lags`` / ``input_lags`` too (docs/controller.md §13.4: the
regressor's histories, the realization built here in NumPy, its DC gain from the bordered
determinant of the realization rather than the summed model's Cramer rule).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import numpy as np

from . import loop
from .control import K_MAX_CAP, RESIDUAL_TOL, X_NORM_CAP
from .control.base import N_XI
from .physics import plant
from .physics.params import R0_NOMINAL, R3_INITIAL, R3_MAX, U_MAX, U_MIN, U_SCALE

_C = np.array([[0.0, 0.0, 1.0]])
#: the kinds this loop knows
KINDS = ("dmac", "pi", "pi-raw", "pi-normalized", "pi-scheduled", "pi-table")


class ReferenceRun(NamedTuple):
    """Histories [case, step] of the reference loop, and its stepping time."""

    thrust: np.ndarray  # [N], NaN after burnout
    u: np.ndarray
    K: np.ndarray  # [case, step, 4], the gain applied
    gain_accepted: np.ndarray
    elapsed_s: float  # wall time of the steps (the per-case compilations excluded)


def scipy_gain(Theta, Q, R, K_prev, sign_guard: bool):
    """``(K, accepted, dc_gain)``: the LQI gain of Theta's (A, B) from SciPy's DARE with the
    acceptance test of docs/controller.md §5; ``K_prev`` where it fails."""
    return scipy_gain_ss(Theta[:, :N_XI], Theta[:, N_XI:N_XI + 1], _C, Q, R, K_prev, sign_guard)


def realize_lagged(Theta, n_y: int, n_u: int):
    """``(A_ss, B_ss, C_ss)``: the realization of the lagged increment model Theta = [A_0 ..
    A_{n_y-1}, B_0 .. B_{n_u-1} (, c)] on z = [dxi_k; ..; dxi_{k-n_y+1}; du_{k-1}; ..;
    du_{k-n_u+1}] (docs/controller.md §13.4), in NumPy."""
    n_z = N_XI * n_y + n_u - 1
    A = np.zeros((n_z, n_z))
    B = np.zeros((n_z, 1))
    for i in range(n_y):
        A[:N_XI, N_XI * i:N_XI * (i + 1)] = Theta[:, N_XI * i:N_XI * (i + 1)]
        if i >= 1:
            A[N_XI * i:N_XI * (i + 1), N_XI * (i - 1):N_XI * i] = np.eye(N_XI)
    B[:N_XI, 0] = Theta[:, N_XI * n_y]
    for j in range(1, n_u):  # slot of du_{k-j}
        A[:N_XI, N_XI * n_y + j - 1] = Theta[:, N_XI * n_y + j]
        if j == 1:
            B[N_XI * n_y, 0] = 1.0
        else:
            A[N_XI * n_y + j - 1, N_XI * n_y + j - 2] = 1.0
    C = np.zeros((1, n_z))
    C[0, :N_XI] = _C[0]
    return A, B, C


def scipy_gain_ss(A, B, C, Q, R, K_prev, sign_guard: bool):
    """:func:`scipy_gain` for any (A, B, C) of one input and one output: the LQI augmentation,
    SciPy's DARE and the acceptance test of docs/controller.md §5; ``K_prev`` where it fails."""
    import scipy.linalg as sla

    n = A.shape[0]
    Aa = np.block([[A, np.zeros((n, 1))], [-C, np.ones((1, 1))]])
    Ba = np.vstack([B, np.zeros((1, 1))])
    M = np.eye(n) - A
    den = np.linalg.det(M)
    g = (-np.linalg.det(np.block([[M, B], [C, np.zeros((1, 1))]])) / den
         if den != 0.0 else np.nan)
    try:
        X = sla.solve_discrete_are(Aa, Ba, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return K_prev, False, g
    S = R + Ba.T @ X @ Ba
    BtXA = Ba.T @ X @ Aa
    K = -np.linalg.solve(S, BtXA)
    AtXA = Aa.T @ X @ Aa
    corr = BtXA.T @ np.linalg.solve(S, BtXA)
    res = np.linalg.norm(AtXA - X - corr + Q) / (
        np.linalg.norm(AtXA) + np.linalg.norm(X) + np.linalg.norm(corr) + np.linalg.norm(Q))
    rho = np.max(np.abs(np.linalg.eigvals(Aa + Ba @ K)))
    ok = bool(np.all(np.isfinite(X)) and np.all(np.isfinite(K)) and rho < 1.0
              and res < RESIDUAL_TOL and np.linalg.norm(X) < X_NORM_CAP
              and np.max(np.abs(K)) < K_MAX_CAP)
    if sign_guard:
        ok = ok and bool(np.isfinite(g) and g < 0.0)
    return (K if ok else K_prev), ok, g


def reference_slope(altitude, mach, ccfg) -> float:
    """s(h, M) [N/mm] of a ``pi-scheduled`` config: SciPy's linear interpolation of log(-s) on
    the config's grid, the point clipped into the grid (the edge held outside)."""
    from scipy.interpolate import RegularGridInterpolator

    H, M = np.asarray(ccfg.altitudes_m, float), np.asarray(ccfg.machs, float)
    f = RegularGridInterpolator((H, M), np.log(-np.asarray(ccfg.slopes, float)))
    pt = [np.clip(float(altitude), H[0], H[-1]), np.clip(float(mach), M[0], M[-1])]
    return -float(np.exp(f([pt])[0]))


def reference_table_gains(altitude, mach, ccfg) -> tuple[float, float]:
    """``(kp, ki)`` [mm/N] of a ``pi-table`` config: SciPy's linear interpolation of each gain's
    4 x 4 table (fields ``kp_IJ``, ``ki_IJ``), the point clipped into the grid."""
    from scipy.interpolate import RegularGridInterpolator

    H, M = np.asarray(ccfg.altitudes_m, float), np.asarray(ccfg.machs, float)
    pt = [np.clip(float(altitude), H[0], H[-1]), np.clip(float(mach), M[0], M[-1])]
    out = []
    for gain in ("kp", "ki"):
        T = np.array([[getattr(ccfg, f"{gain}_{i}{j}") for j in range(M.size)]
                      for i in range(H.size)], float)
        out.append(float(RegularGridInterpolator((H, M), T)([pt])[0]))
    return out[0], out[1]


def simulate_reference(cases: loop.CaseInputs, cfg: loop.LoopConfig, eq) -> ReferenceRun:
    """Run every case of the batch ``cases`` on its own, step by step (see the module)."""
    ccfg = cfg.controller
    if ccfg.kind not in (*KINDS, "dmac-incr"):
        raise ValueError("the reference loop knows 'dmac' and 'pi' (and 'pi-raw', "
                         "'pi-normalized', 'pi-scheduled', 'pi-table', 'dmac-incr'), not "
                         f"{ccfg.kind!r}")
    solve = jax.jit(lambda pr, r0, r3, g: plant.solve(pr, r0, r3, eq, cfg.plant, guess=g,
                                                      n_iter=cfg.warm_iters))
    cold = jax.jit(lambda pr: plant.solve(pr, R0_NOMINAL, R3_INITIAL, eq, cfg.plant))
    env = jax.jit(lambda pr: loop.envelope_bounds(pr, eq, cfg.plant))
    n_cases, n_steps = cases.command.shape
    n_y, n_u = getattr(ccfg, "output_lags", 1), getattr(ccfg, "input_lags", 1)
    lagged = n_y > 1 or n_u > 1
    n_z = N_XI * n_y + n_u - 1
    thrust = np.full((n_cases, n_steps), np.nan)
    u_hist = np.zeros((n_cases, n_steps))
    K_hist = np.zeros((n_cases, n_steps, n_z + 1))
    acc_hist = np.zeros((n_cases, n_steps), bool)
    elapsed = 0.0
    for i in range(n_cases):
        case = jax.tree_util.tree_map(lambda a, i=i: a[i], cases)
        pr = case.params
        first = cold(pr)
        y0 = np.array([float(first.p_t4), float(first.X_CO), float(first.thrust)])
        b = env(pr)
        lo, hi = np.asarray(b.lo, float), np.asarray(b.hi, float)
        if ccfg.centred_bounds:
            half = 0.5 * (hi - lo)
            lo, hi = y0 - half, y0 + half
        noise = np.asarray(loop.excitation(case, n_steps, ccfg.noise_variance))
        cmd = np.asarray(case.command, float)
        dmac = ccfg.kind == "dmac"
        if ccfg.kind == "pi-scheduled":
            s_h = reference_slope(pr.altitude, pr.mach, ccfg)
            kp_s = ccfg.lp * ccfg.gain_scale / s_h
            ki_s = ccfg.li * ccfg.gain_scale / s_h
        elif ccfg.kind == "pi-table":
            kp_s, ki_s = (g * ccfg.gain_scale
                          for g in reference_table_gains(pr.altitude, pr.mach, ccfg))
        incr = ccfg.kind == "dmac-incr"
        n_lin = N_XI * n_y + n_u  # the linear part of the regressor (N_XI + 1 without lags)
        n_reg = n_lin + int((dmac or incr) and ccfg.affine)
        Theta, P = np.zeros((N_XI, n_reg)), np.eye(n_reg) / float(case.R_theta)
        lam = float(case.lam)
        Q, R = float(case.R_1) * np.eye(n_z + 1), np.array([[float(case.R_2)]])
        K = np.zeros((1, n_z + 1))
        if dmac or incr:
            K[0, n_z] = ccfg.kq_init
        if incr:
            Q = Q @ np.diag([1.0] * n_z + [ccfg.error_weight])
            lam_vec = np.array([lam] * n_lin + [ccfg.lam_c or lam] * (n_reg - n_lin))
            e_prev = 0.0
            # histories, newest first: dxi_{k-1}, dxi_{k-2}, ..; du_{k-1}, du_{k-2}, .. (0
            # before the start)
            dxi_h, du_h = [np.zeros(N_XI)] * n_y, [0.0] * n_u
        guess, r_3, burnt, q, xi_prev, u_prev = first.guess, R3_INITIAL, False, 0.0, None, 0.0
        jax.block_until_ready(solve(pr, R0_NOMINAL, r_3, guess))  # compile outside the clock
        t0 = time.perf_counter()
        for k in range(n_steps):
            o = solve(pr, R0_NOMINAL - U_SCALE * u_prev, r_3, guess)
            y = np.array([float(o.p_t4), float(o.X_CO), float(o.thrust)])
            xi = 2.0 * (y - lo) / (hi - lo) - 1.0
            e = 2.0 * (cmd[k] - lo[2]) / (hi[2] - lo[2]) - 1.0 - xi[2]
            if incr:
                dxi = xi - xi_prev if k >= 1 else np.zeros(N_XI)
                if k >= 2:  # RLS on s-scaled increments, a forgetting factor per parameter
                    sc = ccfg.increment_scale
                    phi = np.concatenate([sc * np.concatenate(dxi_h), sc * np.array(du_h),
                                          [1.0] * (n_reg - n_lin)])
                    Pt = P / np.sqrt(np.outer(lam_vec, lam_vec))
                    Pphi = Pt @ phi
                    P = Pt - np.outer(Pphi, Pphi) / (1.0 + phi @ Pphi)
                    P = 0.5 * (P + P.T)
                    Theta = Theta + np.outer(sc * dxi - Theta @ phi, phi @ P)
                if lagged:
                    A_ss, B_ss, C_ss = realize_lagged(Theta, n_y, n_u)
                    K, acc_hist[i, k], _ = scipy_gain_ss(A_ss, B_ss, C_ss, Q, R, K,
                                                         ccfg.sign_guard)
                    z = np.concatenate([dxi, *dxi_h[:n_y - 1], du_h[:n_u - 1]])
                else:
                    K, acc_hist[i, k], _ = scipy_gain(Theta, Q, R, K, ccfg.sign_guard)
                    z = dxi
                u = float(np.clip(u_prev + K[0, :n_z] @ z + K[0, n_z] * e_prev + noise[k],
                                  U_MIN, U_MAX))
                thrust[i, k] = np.nan if burnt else y[2]
                u_hist[i, k], K_hist[i, k] = u, K[0]
                grown = r_3 + float(o.rdot) * cfg.dt
                burnt = burnt or grown >= R3_MAX
                r_3 = min(grown, R3_MAX)
                e_prev = e
                dxi_h, du_h = [dxi, *dxi_h[:-1]], [u - u_prev, *du_h[:-1]]
                guess, xi_prev, u_prev = o.guess, xi, u
                continue
            if dmac:
                if k >= 1:  # RLS with forgetting (docs/controller.md §3 step 2)
                    phi = np.concatenate([xi_prev, [u_prev], [1.0] * (n_reg - N_XI - 1)])
                    Pphi = P @ phi
                    P = (P - np.outer(Pphi, Pphi) / (lam + phi @ Pphi)) / lam
                    P = 0.5 * (P + P.T)
                    Theta = Theta + np.outer(xi - Theta @ phi, phi @ P)
                K_old = K
                if ccfg.gain != "none":
                    K, acc_hist[i, k], _ = scipy_gain(Theta, Q, R, K, ccfg.sign_guard)
                K_use = K if ccfg.timing == "paper" else K_old
                u_raw = K_use[0, :N_XI] @ xi + K_use[0, N_XI] * q + noise[k]
                kq = K_use[0, N_XI]
            elif ccfg.kind in ("pi-scheduled", "pi-table"):  # integrates ki e (in mm)
                e = cmd[k] - y[2]
                K_use = np.array([[0.0, 0.0, 0.0, ki_s]])
                u_raw = kp_s * e + (q + ki_s * e) + noise[k]
                kq, e = 1.0, ki_s * e  # the integrator's increment
            else:
                if ccfg.kind == "pi-raw":
                    e = cmd[k] - y[2]
                elif ccfg.kind == "pi-normalized":
                    e = (cmd[k] - y[2]) / cmd[k]
                kp, ki = ccfg.kp * ccfg.gain_scale, ccfg.ki * ccfg.gain_scale
                K_use = np.array([[0.0, 0.0, 0.0, ki]])
                u_raw = kp * e + ki * (q + e) + noise[k]
                kq = ki
            u = float(np.clip(u_raw, U_MIN, U_MAX))
            windup = ccfg.anti_windup and u != u_raw and (u_raw - u) * kq * e > 0
            q = q if windup else q + e
            thrust[i, k] = np.nan if burnt else y[2]
            u_hist[i, k], K_hist[i, k] = u, K_use[0]
            grown = r_3 + float(o.rdot) * cfg.dt
            burnt = burnt or grown >= R3_MAX
            r_3 = min(grown, R3_MAX)
            guess, xi_prev, u_prev = o.guess, xi, u
        elapsed += time.perf_counter() - t0
    return ReferenceRun(thrust, u_hist, K_hist, acc_hist, elapsed)
