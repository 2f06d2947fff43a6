"""LQI design for ONE identified system: augmentation, DARE by SDA, residual, DC gain, the
acceptance test and the safe DMAC gain.

Every function works on ONE system and is ``jax.vmap``-able over a batch; shape-setting
arguments (``iters``, ``n_xi``) are static. The batched fast path that replaces
:func:`dmac_gain` inside the loop is :func:`sfrj.control.hewer_gain` (module ``_hewer``).
Pure JAX in float64 (``import sfrj`` enables x64).
Spec: ``docs/controller.md`` §3-§6 (LQI, acceptance test, SDA).

Nomenclature (paper, "Dynamic Mode Adaptive Control"; docs/controller.md §2)

=============  =====================================================================
symbol         meaning
=============  =====================================================================
``xi``         measured normalized state xi_k = [p_t4; X_CO; thrust] in R^3 [-]
``u``          input (cowl command, 0.001 m per unit) [-]
``regressor``  RLS regressor phi_{k-1} = [xi_{k-1}; u_{k-1}] (or [xi; u; 1], affine)
``Theta``      RLS estimate [A B] (or [A B c], affine), Proposition of the paper
``P``          RLS covariance (``P`` is used for nothing else), P_0 = R_theta^-1 I
``lam``        forgetting factor lambda (paper: 0.999)
``q``          integrator state, q_{k+1} = q_k + (r_k - y_k) (unit step, Ts = 1)
``Aa, Ba``     LQI augmentation [[A, 0], [-C, 1]], [[B], [0]]
``Q, R``       LQI weights R_1 (over [xi; q]) and R_2 of the paper
``X``          stabilizing DARE solution for (Aa, Ba, Q, R)
``K``          DMAC gain, paper sign: u = K [xi; q] = -K_lqr [xi; q]
=============  =====================================================================

Sign conventions. ``lqr_gain_from_X`` returns the textbook LQR gain (u = -K_lqr x);
``lqi_gain`` and ``dmac_gain`` return the DMAC gain K = -K_lqr, so that
``lqi_gain(A, B, C, Q, R) == -control.dlqr(A, B, Q, R, integral_action=-C)[0]``
(python-control 0.10 augments with ``[[A, 0], [C_int, I]]``, hence ``-C``).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

# Acceptance thresholds of docs/controller.md §5 (the "recommended acceptance test").
CERT_TOL = 1e-8  # ||A_k||_F after the doublings: certifies the *stabilizing* solution
RESIDUAL_TOL = 1e-8  # relative DARE residual
X_NORM_CAP = 1e8  # ||X||_F cap: round-off-reachable unstable modes give finite huge X (§5.4)
K_MAX_CAP = 1e6  # max|K| cap
# Snap A_k to exactly 0 below this (x86 subnormal arithmetic is ~100x slower), docs/controller.md §6.1.
SNAP_TOL = 1e-100


def _sym(M):
    return 0.5 * (M + jnp.swapaxes(M, -1, -2))


def _as2d(R):
    return jnp.atleast_2d(jnp.asarray(R, dtype=jnp.float64))



# --------------------------------------------------------------------------------------------
# 2. LQI augmentation (docs/controller.md §3 step 4, §4)
# --------------------------------------------------------------------------------------------


def lqi_augment(A, B, C):
    """Augment (A, B) with a unit-step integrator of r - y (docs/controller.md §3 step 4).

    q_{k+1} = q_k + (r_k - y_k), y = C xi (regulator form r = 0), i.e. MATLAB ``lqi`` with
    Ts = 1 (docs/controller.md §4).

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, m)
    C : array, shape (p, n)

    Returns
    -------
    Aa : jax.Array, shape (n + p, n + p)
        ``[[A, 0], [-C, I_p]]``.
    Ba : jax.Array, shape (n + p, m)
        ``[[B], [0]]``.
    """
    A = jnp.asarray(A, dtype=jnp.float64)
    B = jnp.asarray(B, dtype=jnp.float64)
    C = jnp.atleast_2d(jnp.asarray(C, dtype=jnp.float64))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Aa = jnp.block([[A, jnp.zeros((n, p))], [-C, jnp.eye(p)]])
    Ba = jnp.concatenate([B, jnp.zeros((p, m))], axis=0)
    return Aa, Ba


# --------------------------------------------------------------------------------------------
# 3. DARE by structure-preserving doubling (docs/controller.md §6.1)
# --------------------------------------------------------------------------------------------


def sda_dare(A, B, Q, R, iters: int = 30):
    """Stabilizing solution of the DARE by SDA, fixed iteration count (docs/controller.md §6.1).

    Solves X = A^T X A - A^T X B (R + B^T X B)^-1 B^T X A + Q with the doubling
    A_0 = A, G_0 = B R^-1 B^T, H_0 = Q, W = I + G_k H_k,
    A_{k+1} = A_k W^-1 A_k, G_{k+1} = G_k + A_k W^-1 G_k A_k^T,
    H_{k+1} = H_k + A_k^T H_k W^-1 A_k (one LU solve with the stacked right-hand side
    [A_k, G_k]). H_k is the value-iteration iterate after 2^k steps; A_k -> 0 iff the limit is
    the stabilizing solution, so ||A_k||_F is a free certificate (no eigenvalues needed).

    Never raises: an unstabilizable pair gives a large or non-finite certificate.

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, m)
    Q : array, shape (n, n)
        State weight, symmetric positive semidefinite.
    R : array, shape (m, m) or scalar
        Input weight, symmetric positive definite.
    iters : int, static
        Number of doublings; 30 certifies closed-loop spectral radii up to about 1 - 2e-8
        (docs/controller.md §6.3).

    Returns
    -------
    X : jax.Array, shape (n, n)
        The (symmetrized) last H_k.
    A_k_norm : jax.Array, scalar
        ||A_k||_F after the last doubling (the stabilizing certificate).
    """
    A = jnp.asarray(A, dtype=jnp.float64)
    B = jnp.asarray(B, dtype=jnp.float64)
    Q = jnp.asarray(Q, dtype=jnp.float64)
    R = _as2d(R)
    n = A.shape[0]
    eye = jnp.eye(n, dtype=jnp.float64)
    G0 = _sym(B @ jnp.linalg.solve(R, B.T))
    H0 = _sym(Q)

    def doubling(carry, _):
        Ak, Gk, Hk = carry
        W = eye + Gk @ Hk  # eig(G H) >= 0, so W is always invertible
        S = jnp.linalg.solve(W, jnp.concatenate([Ak, Gk], axis=1))
        WA, WG = S[:, :n], S[:, n:]
        A_next = Ak @ WA
        G_next = _sym(Gk + Ak @ WG @ Ak.T)
        H_next = _sym(Hk + Ak.T @ Hk @ WA)
        A_next = jnp.where(jnp.max(jnp.abs(A_next)) < SNAP_TOL, 0.0, A_next)
        return (A_next, G_next, H_next), None

    (Ak, _, X), _ = lax.scan(doubling, (A, G0, H0), None, length=iters)
    return X, jnp.linalg.norm(Ak)


# --------------------------------------------------------------------------------------------
# 4. Residual and gain from X
# --------------------------------------------------------------------------------------------


def dare_residual(A, B, Q, R, X):
    """Relative DARE residual of a candidate X.

    ``||A^T X A - X - A^T X B (R + B^T X B)^-1 B^T X A + Q||_F`` divided by the sum of the
    Frobenius norms of the four terms (a backward-error-like normalization: round-off gives
    ~1e-16 whatever the size of X).

    Parameters
    ----------
    A, B, Q, R : arrays
        As in :func:`sda_dare`.
    X : array, shape (n, n)
        Candidate solution.

    Returns
    -------
    jax.Array, scalar
        Relative residual (NaN/inf if X is not finite).
    """
    A = jnp.asarray(A, dtype=jnp.float64)
    B = jnp.asarray(B, dtype=jnp.float64)
    Q = jnp.asarray(Q, dtype=jnp.float64)
    R = _as2d(R)
    BtX = B.T @ X
    BtXA = BtX @ A
    S = _sym(R + BtX @ B)
    AtXA = A.T @ X @ A
    corr = BtXA.T @ jnp.linalg.solve(S, BtXA)
    res = AtXA - X - corr + Q
    scale = jnp.linalg.norm(AtXA) + jnp.linalg.norm(X) + jnp.linalg.norm(corr) + jnp.linalg.norm(Q)
    return jnp.linalg.norm(res) / jnp.maximum(scale, jnp.finfo(jnp.float64).tiny)


def lqr_gain_from_X(A, B, R, X):
    """LQR gain K_lqr = (R + B^T X B)^-1 B^T X A (textbook sign: u = -K_lqr x).

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, m)
    R : array, shape (m, m) or scalar
    X : array, shape (n, n)

    Returns
    -------
    jax.Array, shape (m, n)
    """
    B = jnp.asarray(B, dtype=jnp.float64)
    BtX = B.T @ X
    return jnp.linalg.solve(_sym(_as2d(R) + BtX @ B), BtX @ jnp.asarray(A, dtype=jnp.float64))


# --------------------------------------------------------------------------------------------
# 5. LQI gain with the DMAC sign
# --------------------------------------------------------------------------------------------


def lqi_gain(A, B, C, Q, R, iters: int = 30):
    """DMAC LQI gain K = -K_lqr of the augmented system (paper; docs/controller.md §3 steps 4–6, §4).

    Equal to ``-control.dlqr(A, B, Q, R, integral_action=-C)[0]``; the control law is
    u = K [xi; q] with q_{k+1} = q_k + (r_k - y_k). No acceptance test here: see
    :func:`dmac_gain`.

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, 1)
    C : array, shape (1, n) or (n,)
    Q : array, shape (n + 1, n + 1)
        Weight over [xi; q] (paper: R_1 = I_4).
    R : array, shape (1, 1) or scalar
        Input weight (paper: R_2 = 1).
    iters : int, static
        SDA doublings.

    Returns
    -------
    jax.Array, shape (1, n + 1)
    """
    Aa, Ba = lqi_augment(A, B, C)
    X, _ = sda_dare(Aa, Ba, Q, R, iters=iters)
    return -lqr_gain_from_X(Aa, Ba, R, X)


# --------------------------------------------------------------------------------------------
# 6. The safe DMAC gain with the acceptance test (docs/controller.md §5)
# --------------------------------------------------------------------------------------------


class GainResult(NamedTuple):
    """Outcome of one DMAC gain synthesis (all leaves are arrays; batch dims lead under vmap).

    Attributes
    ----------
    K : (1, n_xi + 1) gain in the DMAC sign, the candidate if accepted, else ``K_prev``
    accepted : bool, the acceptance test of docs/controller.md §5 (and the sign guard, if on)
    dc_gain : identified DC gain g = C (I - A)^-1 B [-] (NaN if I - A is exactly singular)
    X_norm : ||X||_F of the candidate DARE solution
    residual : relative DARE residual of the candidate
    certificate : ||A_k||_F after the SDA doublings (or 0 where a Lyapunov certificate held,
        in :func:`hewer_gain`)
    """

    K: jax.Array
    accepted: jax.Array
    dc_gain: jax.Array
    X_norm: jax.Array
    residual: jax.Array
    certificate: jax.Array


def dc_gain(A, B, C):
    """DC gain g = C (I - A)^-1 B of a SISO model, by a bordered determinant (docs/controller.md §5.3).

    g = -det([[I - A, B], [C, 0]]) / det(I - A) (Schur complement). Both determinants come from
    backward-stable LU factorizations; the ratio never raises. Where det(I - A) is exactly 0 the
    result is NaN; where I - A is nearly singular it is large, with the correct sign of the
    ratio.

    Parameters
    ----------
    A : array, shape (n, n)
    B : array, shape (n, 1) or (n,)
    C : array, shape (1, n) or (n,)

    Returns
    -------
    jax.Array, scalar [-]
    """
    A = jnp.asarray(A, dtype=jnp.float64)
    n = A.shape[0]
    b = jnp.reshape(jnp.asarray(B, dtype=jnp.float64), (n, 1))
    c = jnp.reshape(jnp.asarray(C, dtype=jnp.float64), (1, n))
    M = jnp.eye(n) - A
    den = jnp.linalg.det(M)
    num = jnp.linalg.det(jnp.block([[M, b], [c, jnp.zeros((1, 1))]]))
    safe_den = jnp.where(den == 0.0, 1.0, den)
    return jnp.where(den == 0.0, jnp.nan, -num / safe_den)


def _accept(X, K, certificate, residual, g, sign_guard):
    """The acceptance test of docs/controller.md §5, plus the optional known-sign guard (dT/du < 0)."""
    x_norm = jnp.linalg.norm(X)
    ok = (
        jnp.all(jnp.isfinite(X))
        & jnp.all(jnp.isfinite(K))
        & (certificate < CERT_TOL)
        & (residual < RESIDUAL_TOL)
        & (x_norm < X_NORM_CAP)
        & (jnp.max(jnp.abs(K)) < K_MAX_CAP)
    )
    # NaN compares False: an undefined DC gain never passes the guard. Works with a Python or a
    # traced bool for sign_guard.
    guard_ok = jnp.isfinite(g) & (g < 0.0)
    return ok & jnp.logical_or(jnp.logical_not(sign_guard), guard_ok), x_norm


def dmac_gain(Theta, C, Q, R, K_prev, *, n_xi: int = 3, sign_guard=False, iters: int = 30):
    """The safe DMAC gain: LQI by SDA-30, acceptance test, keep the previous gain if rejected.

    docs/controller.md §3 steps 3–6 and §5: A = Theta[:, :n_xi], B = Theta[:, n_xi:n_xi+1] (a further
    affine column is ignored for the gain); candidate K = -K_lqr of the augmented system.
    Accepted iff X and K are finite, ||A_k||_F < 1e-8 after the doublings, the relative DARE
    residual < 1e-8, ||X||_F < 1e8 and max|K| < 1e6, and (``sign_guard``) C (I-A)^-1 B < 0.

    Parameters
    ----------
    Theta : array, shape (n_xi, n_reg)
        RLS estimate [A B] or [A B c].
    C : array, shape (1, n_xi) or (n_xi,)
        Output map (paper: [0 0 1]).
    Q : array, shape (n_xi + 1, n_xi + 1)
        LQI weight over [xi; q] (paper: I_4).
    R : array, shape (1, 1) or scalar
        Input weight (paper: 1).
    K_prev : array, shape (1, n_xi + 1)
        Gain returned when the candidate is rejected (zeros before the first acceptance).
    n_xi : int, static
        Number of states.
    sign_guard : bool
        Known-sign guard of docs/controller.md §5 (not in the paper): require a negative DC gain.
    iters : int, static
        SDA doublings (docs/controller.md §6.3: use 30).

    Returns
    -------
    GainResult
    """
    Theta = jnp.asarray(Theta, dtype=jnp.float64)
    A = Theta[:, :n_xi]
    B = Theta[:, n_xi : n_xi + 1]
    Aa, Ba = lqi_augment(A, B, C)
    X, cert = sda_dare(Aa, Ba, Q, R, iters=iters)
    K_cand = -lqr_gain_from_X(Aa, Ba, R, X)
    residual = dare_residual(Aa, Ba, Q, R, X)
    g = dc_gain(A, B, C)
    accepted, x_norm = _accept(X, K_cand, cert, residual, g, sign_guard)
    K_prev = jnp.asarray(K_prev, dtype=jnp.float64).reshape(K_cand.shape)
    K = jnp.where(accepted, K_cand, K_prev)
    return GainResult(K, accepted, g, x_norm, residual, cert)



# --------------------------------------------------------------------------------------------
# 7. The state-space realization of a lagged (ARX) increment model (docs/controller.md §13.4)
# --------------------------------------------------------------------------------------------


def lagged_dims(n_xi: int, output_lags: int, input_lags: int) -> int:
    """n_z = n_xi n_y + n_u - 1, the state dimension of :func:`lagged_realization`."""
    return n_xi * output_lags + input_lags - 1


def lagged_realization(Theta, output_lags: int, input_lags: int, n_xi: int = 3):
    """State-space realization (A_ss, B_ss) of the ARX model on increments (one case).

    The model dxi_{k+1} = sum_i A_i dxi_{k-i} + sum_j B_j du_{k-j} (i < n_y, j < n_u) with
    Theta = [A_0 .. A_{n_y-1}, B_0 .. B_{n_u-1} (, c)] (a further affine column is ignored),
    realized on z_k = [dxi_k; dxi_{k-1}; ..; dxi_{k-n_y+1}; du_{k-1}; ..; du_{k-n_u+1}]:
    the first n_xi rows [A_0 .. A_{n_y-1}, B_1 .. B_{n_u-1}], then the shift rows (identity
    blocks moving each dxi one slot down, du_{k-1} <- the input, du_{k-j} <- du_{k-j+1});
    B_ss = [B_0; 0; 1 at the du_{k-1} slot; 0]. With n_y = n_u = 1 this is (A, B).

    Parameters
    ----------
    Theta : array, shape (n_xi, n_xi n_y + n_u (+ 1))
    output_lags, input_lags : int, static
        n_y >= 1 and n_u >= 1.
    n_xi : int, static

    Returns
    -------
    A_ss : jax.Array, shape (n_z, n_z)
    B_ss : jax.Array, shape (n_z, 1)
        n_z = :func:`lagged_dims` (n_xi, n_y, n_u).
    """
    Theta = jnp.asarray(Theta, dtype=jnp.float64)
    n_y, n_u = output_lags, input_lags
    n_z = lagged_dims(n_xi, n_y, n_u)
    nb = n_xi * n_y  # first column of B_0
    top = jnp.concatenate([Theta[:, :nb], Theta[:, nb + 1:nb + n_u]], axis=1)  # (n_xi, n_z)
    A = jnp.zeros((n_z, n_z)).at[:n_xi].set(top)
    for i in range(1, n_y):  # dxi_{k-i} <- dxi_{k-i+1}
        r = n_xi * i
        A = A.at[r:r + n_xi, r - n_xi:r].set(jnp.eye(n_xi))
    for j in range(2, n_u):  # du_{k-j} <- du_{k-j+1}
        A = A.at[nb + j - 1, nb + j - 2].set(1.0)
    B = jnp.zeros((n_z, 1)).at[:n_xi, 0].set(Theta[:, nb])
    if n_u > 1:
        B = B.at[nb, 0].set(1.0)  # du_{k-1} <- du_k
    return A, B


def lagged_output_map(C, output_lags: int, input_lags: int):
    """C_ss = [C, 0, .., 0] (1, n_z): the output is read from dxi_k alone."""
    C = jnp.reshape(jnp.asarray(C, dtype=jnp.float64), (1, -1))
    n_z = lagged_dims(C.shape[1], output_lags, input_lags)
    return jnp.concatenate([C, jnp.zeros((1, n_z - C.shape[1]))], axis=1)
