"""DMAC control core: matrix RLS, LQI augmentation, batched DARE by SDA, the safe DMAC gain.

Pure JAX in float64 (``import sfrj`` enables x64). Every function works on ONE system and is
``jax.vmap``-able over a batch; shape-setting arguments (``iters``, ``n_xi``) are static.
Spec: ``dmac.md`` §2–§6 (loop, RLS, LQI, acceptance test, SDA) and §11 (warm Hewer fast path).

Nomenclature (paper, "Dynamic Mode Adaptive Control"; dmac.md §2)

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
import numpy as np
from jax import lax

# Acceptance thresholds of dmac.md §5 (the "recommended acceptance test").
CERT_TOL = 1e-8  # ||A_k||_F after the doublings: certifies the *stabilizing* solution
RESIDUAL_TOL = 1e-8  # relative DARE residual
X_NORM_CAP = 1e8  # ||X||_F cap: round-off-reachable unstable modes give finite huge X (§5.4)
K_MAX_CAP = 1e6  # max|K| cap
# Snap A_k to exactly 0 below this (x86 subnormal arithmetic is ~100x slower), dmac.md §6.1.
SNAP_TOL = 1e-100


def _sym(M):
    return 0.5 * (M + jnp.swapaxes(M, -1, -2))


def _as2d(R):
    return jnp.atleast_2d(jnp.asarray(R, dtype=jnp.float64))


# --------------------------------------------------------------------------------------------
# 1. Matrix RLS with exponential forgetting (paper, Proposition; dmac.md §3 step 2)
# --------------------------------------------------------------------------------------------


def rls_init(n_xi: int = 3, n_reg: int = 4, R_theta: float = 1e2):
    """Initial RLS state Theta_0 = 0, P_0 = R_theta^-1 I (paper, Proposition; dmac.md §2).

    Parameters
    ----------
    n_xi : int
        Number of measured states (rows of Theta) [-].
    n_reg : int
        Regressor length: 4 for [xi; u], 5 for the affine variant [xi; u; 1] [-].
    R_theta : float
        Regularization weight R_theta (a scalar times I); the paper uses 1e2 [-].

    Returns
    -------
    Theta : jax.Array, shape (n_xi, n_reg)
        Zeros.
    P : jax.Array, shape (n_reg, n_reg)
        ``I / R_theta``.
    """
    Theta = jnp.zeros((n_xi, n_reg), dtype=jnp.float64)
    P = jnp.eye(n_reg, dtype=jnp.float64) / R_theta
    return Theta, P


def rls_update(Theta, P, regressor, xi, lam):
    """One matrix-RLS step with exponential forgetting (paper, Proposition; dmac.md §3 step 2).

    Minimizes J_k(Theta) = sum_{i=1}^k lam^(k-i) ||xi_i - Theta phi_{i-1}||^2
    + lam^k tr((Theta - Theta_0) R_theta (Theta - Theta_0)^T) recursively (the paper prints
    xi_k / phi_{k-1} inside the sum: a typo, dmac.md §3 notes):

        gamma = lam + phi^T P phi
        P    <- (P - (P phi)(P phi)^T / gamma) / lam,   then P <- (P + P^T) / 2
        Theta <- Theta + (xi - Theta phi)(phi^T P_new)

    ``phi^T P_new`` equals ``(P_old phi)^T / gamma``, the usual RLS gain.

    Parameters
    ----------
    Theta : array, shape (n_xi, n_reg)
        Current estimate.
    P : array, shape (n_reg, n_reg)
        Current covariance (symmetric positive definite).
    regressor : array, shape (n_reg,)
        phi_{k-1}: the previous state and the previous *applied* input (and 1, affine).
    xi : array, shape (n_xi,)
        xi_k, the state measured after phi_{k-1}.
    lam : float
        Forgetting factor in (0, 1] [-].

    Returns
    -------
    Theta : jax.Array, shape (n_xi, n_reg)
    P : jax.Array, shape (n_reg, n_reg)
    """
    phi = jnp.asarray(regressor, dtype=jnp.float64)
    xi = jnp.asarray(xi, dtype=jnp.float64)
    Pphi = P @ phi
    gamma = lam + phi @ Pphi
    P_new = _sym((P - jnp.outer(Pphi, Pphi) / gamma) / lam)
    Theta_new = Theta + jnp.outer(xi - Theta @ phi, phi @ P_new)
    return Theta_new, P_new


# --------------------------------------------------------------------------------------------
# 2. LQI augmentation (dmac.md §3 step 4, §4)
# --------------------------------------------------------------------------------------------


def lqi_augment(A, B, C):
    """Augment (A, B) with a unit-step integrator of r - y (dmac.md §3 step 4).

    q_{k+1} = q_k + (r_k - y_k), y = C xi (regulator form r = 0), i.e. MATLAB ``lqi`` with
    Ts = 1 (dmac.md §4).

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
# 3. DARE by structure-preserving doubling (dmac.md §6.1)
# --------------------------------------------------------------------------------------------


def sda_dare(A, B, Q, R, iters: int = 30):
    """Stabilizing solution of the DARE by SDA, fixed iteration count (dmac.md §6.1).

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
        (dmac.md §6.3).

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
    """DMAC LQI gain K = -K_lqr of the augmented system (paper; dmac.md §3 steps 4–6, §4).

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
# 6. The safe DMAC gain with the acceptance test (dmac.md §5)
# --------------------------------------------------------------------------------------------


class GainResult(NamedTuple):
    """Outcome of one DMAC gain synthesis (all leaves are arrays; batch dims lead under vmap).

    Attributes
    ----------
    K : (1, n_xi + 1) gain in the DMAC sign, the candidate if accepted, else ``K_prev``
    accepted : bool, the acceptance test of dmac.md §5 (and the sign guard, if on)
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
    """DC gain g = C (I - A)^-1 B of a SISO model, by a bordered determinant (dmac.md §5.3).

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
    """The acceptance test of dmac.md §5, plus the optional known-sign guard (dT/du < 0)."""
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

    dmac.md §3 steps 3–6 and §5: A = Theta[:, :n_xi], B = Theta[:, n_xi:n_xi+1] (a further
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
        Known-sign guard of dmac.md §5 (not in the paper): require a negative DC gain.
    iters : int, static
        SDA doublings (dmac.md §6.3: use 30).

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
# 7. Fast path: warm-started Hewer (Newton–Kleinman) with a Lyapunov certificate (dmac.md §11)
# --------------------------------------------------------------------------------------------


# Entry-list kernels. A matrix is a nested list of its entries, a vector a list: each entry is an
# (N,) array over the batch, or a Python float where the LQI augmentation fixes it (the last
# row [-C, 1] and column [0; 1] of Aa, the last entry 0 of Ba). Everything is then elementwise
# over the batch, with no slicing, gathers or scatters, structural zeros and ones drop out at
# trace time, and XLA fuses each stage into a few loops (2.3x faster than batch-last (n, n, N)
# arrays, benchmarks/bench_dare.py). There is no LAPACK call, products are sums in a fixed
# order, so a case's arithmetic is the same scalar sequence whatever the batch size or its
# position in it (a case's result never depends on its peers). m = 1 (one input) throughout: R
# and B^T X B are scalars.


def _is_const(x, v=None):
    return isinstance(x, float) and (v is None or x == v)


def _mul(x, y):
    if _is_const(x, 0.0) or _is_const(y, 0.0):
        return 0.0
    if _is_const(x, 1.0):
        return y
    if _is_const(y, 1.0):
        return x
    return x * y


def _add(*terms):
    out = 0.0
    for t in terms:
        if _is_const(t, 0.0):
            continue
        out = t if _is_const(out, 0.0) else out + t
    return out


def _sub(x, y):
    if _is_const(y, 0.0):
        return x
    if _is_const(x, 0.0):
        return -y
    return x - y


def _el_mm(A, B):
    return [[_add(*[_mul(A[i][p], B[p][j]) for p in range(len(B))]) for j in range(len(B[0]))]
            for i in range(len(A))]


def _el_T(A):
    return [list(r) for r in zip(*A, strict=True)]


def _el_flat(A):
    return [x for r in A for x in r] if isinstance(A[0], list) else list(A)


def _el_sumsq(A):
    return _add(*[_mul(x, x) for x in _el_flat(A)])


def _el_norm(A):
    return jnp.sqrt(_el_sumsq(A))


def _el_finite(A, N):
    ok = jnp.ones(N, bool)
    for x in _el_flat(A):
        if not _is_const(x):
            ok = ok & jnp.isfinite(x)
    return ok


def _el_stack(A, N):
    """Entry lists -> a batch-last array ((n, N) or (n, n, N))."""
    def full(x):
        return jnp.full((N,), x) if _is_const(x) else x
    if isinstance(A[0], list):
        return jnp.stack([jnp.stack([full(x) for x in row]) for row in A])
    return jnp.stack([full(x) for x in A])


def _el_pd(S, N):
    """Symmetric S numerically positive definite: all unpivoted Cholesky pivots > 0."""
    ok = jnp.ones(N, bool)
    S = [list(r) for r in S]
    while S:
        d = S[0][0]
        ok = ok & (d > 0.0)
        S = [[_sub(S[i][j], S[i][0] * S[0][j] / d) for j in range(1, len(S))]
             for i in range(1, len(S))]
    return ok


def _stein_index(n):
    """Unknowns x_ab (a <= b) of the symmetric Stein system; equation (i, j) likewise."""
    return [(a, b) for a in range(n) for b in range(a, n)]


def _el_stein(F, M):
    """Symmetric X with X - F^T X F = M: the n(n+1)/2 system (10 x 10 for n = 4) by Gaussian
    elimination without pivoting and back substitution (dmac.md §11). A bad pivot gives a
    non-finite or wrong X, which the a-posteriori certificate of :func:`_el_hewer` rejects (the
    case then goes to SDA)."""
    pairs = _stein_index(len(F))
    m = len(pairs)
    rows = []
    for r, (i, j) in enumerate(pairs):  # equation (i, j)
        row = []
        for c, (a, b) in enumerate(pairs):  # coefficient of x_ab in (F^T X F)_ij
            coef = (_mul(F[a][i], F[a][j]) if a == b
                    else _add(_mul(F[a][i], F[b][j]), _mul(F[b][i], F[a][j])))
            row.append(_sub(1.0, coef) if r == c else _sub(0.0, coef))
        row.append(M[i][j])
        rows.append(row)
    inv = []
    for k in range(m):
        inv.append(1.0 / rows[k][k])
        for r in range(k + 1, m):
            if _is_const(rows[r][k], 0.0):
                continue
            f = rows[r][k] * inv[k]
            for c in range(k + 1, m + 1):
                rows[r][c] = _sub(rows[r][c], _mul(f, rows[k][c]))
    x = [None] * m
    for k in reversed(range(m)):
        x[k] = _mul(_sub(rows[k][m], _add(*[_mul(rows[k][c], x[c]) for c in range(k + 1, m)])),
                    inv[k])
    X = [[None] * len(F) for _ in F]
    for k, (a, b) in enumerate(pairs):
        X[a][b] = X[b][a] = x[k]
    return X


def _el_lyapunov_ok(X, F, N):
    """X > 0 and X - F^T X F > 0: then rho(F) < 1 whatever produced X."""
    finite = _el_finite(X, N) & _el_finite(F, N)
    n = len(X)
    Xs = [[jnp.where(finite, X[i][j], float(i == j)) for j in range(n)] for i in range(n)]
    Fs = [[F[i][j] if _is_const(F[i][j]) else jnp.where(finite, F[i][j], 0.0)
           for j in range(n)] for i in range(n)]
    D = _el_mm(_el_T(Fs), _el_mm(Xs, Fs))
    D = [[_sub(Xs[i][j], 0.5 * _add(D[i][j], D[j][i])) for j in range(n)] for i in range(n)]
    return finite & _el_pd(Xs, N) & _el_pd(D, N)


def _el_closed_loop(Aa, b, K):
    n = len(b)
    return [[_sub(Aa[i][j], _mul(b[i], K[j])) for j in range(n)] for i in range(n)]


class _HewerCase(NamedTuple):
    """Batch-last outcome of Hewer steps."""

    K_lqr: jax.Array  # (n, N) LQR sign
    X: jax.Array  # (n, n, N) Stein solution of the last step's start gain
    certified: jax.Array  # (N,)
    start_stable: jax.Array  # (N,)
    residual: jax.Array  # (N,)


def _lqi_lists(A, B, C):
    """Entry lists of Aa = [[A, 0], [-C, 1]], Ba = [B; 0] from batch-last A (3, 3, N), B (3, N)
    and a concrete C (1, 3) (its entries become Python constants)."""
    n_xi = A.shape[0]
    c = np.asarray(C, dtype=float).reshape(n_xi)
    Aa = [[A[i, j] for j in range(n_xi)] + [0.0] for i in range(n_xi)]
    Aa.append([-float(v) for v in c] + [1.0])
    return Aa, [B[i] for i in range(n_xi)] + [0.0]


def _el_hewer(Aa, b, Q, R, K, steps, step_tol, res_tol):
    """``steps`` >= 1 Hewer (Newton-Kleinman) steps from K (LQR sign) and the certificate of
    dmac.md §11 step 4, on entry lists: Aa (n x n), b (n), Q (n x n), R (N,), K (n)."""
    fence = lax.optimization_barrier  # keeps XLA from re-fusing (and recomputing) each stage
    n, N = len(b), R.shape[0]
    for s in range(steps):  # static and small: unrolled
        K_old = K
        F = _el_closed_loop(Aa, b, K)
        M = [[_add(Q[i][j], R * K[i] * K[j]) for j in range(n)] for i in range(n)]
        X = fence(_el_stein(F, M))
        if s == 0:
            X0, F0 = X, F
        bX = [_add(*[_mul(b[i], X[i][j]) for i in range(n)]) for j in range(n)]
        S = _add(R, *[_mul(bX[i], b[i]) for i in range(n)])
        bXA = [_add(*[_mul(bX[i], Aa[i][j]) for i in range(n)]) for j in range(n)]
        K = fence([x / S for x in bXA])
    step = (jnp.sqrt(_el_sumsq([_sub(K[i], K_old[i]) for i in range(n)]))
            / jnp.maximum(_el_norm(K), 1e-300))
    # relative DARE residual at X (as dare_residual; here B^T X B is a scalar)
    AtXA = _el_mm(_el_T(Aa), _el_mm(X, Aa))
    corr = [[bXA[i] * bXA[j] / S for j in range(n)] for i in range(n)]
    res = [[_add(_sub(_sub(AtXA[i][j], X[i][j]), corr[i][j]), Q[i][j]) for j in range(n)]
           for i in range(n)]
    scale = _el_norm(AtXA) + _el_norm(X) + _el_norm(corr) + _el_norm(Q)
    residual = _el_norm(res) / jnp.maximum(scale, jnp.finfo(jnp.float64).tiny)
    certified = (_el_lyapunov_ok(X, _el_closed_loop(Aa, b, K), N) & (step < step_tol)
                 & (residual < res_tol) & _el_finite(K, N))
    # Hewer from a stabilizing gain converges monotonically: such a case is worth more steps.
    start_stable = _el_lyapunov_ok(X0, F0, N)
    return _HewerCase(_el_stack(K, N), _el_stack(X, N), certified, start_stable, residual)


def _bl_hewer(A, B, C, Q, R, K, steps, step_tol, res_tol):
    """:func:`_el_hewer` on batch-last arrays: A (3, 3, N), B (3, N), C (1, 3) concrete,
    Q (n, n, N), R (N,), K (n, N) LQR sign."""
    Aa, b = _lqi_lists(A, B, C)
    n = len(b)
    Ql = [[Q[i, j] for j in range(n)] for i in range(n)]
    return _el_hewer(Aa, b, Ql, R, [K[i] for i in range(n)], steps, step_tol, res_tol)


def _bl_fro(A):
    """Frobenius norm over all but the last (batch) axis."""
    flat = A.reshape(-1, A.shape[-1])
    return jnp.sqrt(_add(*[flat[i] * flat[i] for i in range(flat.shape[0])]))


def _bl_det3(M):
    """det of (3, 3, N) by cofactors along the first row."""
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
            - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


def _bl_dc_gain(A, B, C):
    """g = C (I - A)^-1 B for A (3, 3, N), B (3, N), C (1, 3) shared: Cramer's rule.

    NaN where det(I - A) is exactly 0 (as :func:`dc_gain`); otherwise equal to it to round-off.
    """
    M = jnp.eye(3)[:, :, None] - A
    den = _bl_det3(M)
    num = _add(*[C[0, i] * _bl_det3(M.at[:, i].set(B)) for i in range(3)])
    safe = jnp.where(den == 0.0, 1.0, den)
    return jnp.where(den == 0.0, jnp.nan, num / safe)


def _compact_map(mask, fn, size, args, out):
    """Apply batched ``fn`` to the cases where ``mask`` holds, ``size`` at a time.

    A ``lax.while_loop`` over fixed-size compacted chunks (``jnp.nonzero(size=...)``): the work
    is proportional to the number of masked cases, not the batch, and shapes stay static, so it
    runs inside ``lax.scan``. ``out`` (a pytree) holds the defaults; the batch is every leaf's
    first axis.
    """
    N = mask.shape[0]

    def cond(state):
        return jnp.any(state[0])

    def body(state):
        remaining, out = state
        idx = jnp.nonzero(remaining, size=size, fill_value=N)[0]
        valid = idx < N
        sub = jax.tree_util.tree_map(lambda a: a[jnp.where(valid, idx, 0)], args)
        res = fn(*sub)
        dst = jnp.where(valid, idx, N)  # out of range: dropped
        out = jax.tree_util.tree_map(lambda o, r: o.at[dst].set(r, mode="drop"), out, res)
        remaining = remaining.at[dst].set(False, mode="drop")
        return remaining, out

    return lax.while_loop(cond, body, (mask, out))[1]


def hewer_gain(
    Theta,
    C,
    Q,
    R,
    K_prev,
    g_prev,
    *,
    n_xi: int = 3,
    sign_guard=False,
    steps: int = 2,
    extra_rounds: int = 2,
    fallback_size: int = 8,
    iters: int = 30,
    step_tol: float = 1e-6,
    res_tol: float = 1e-10,
):
    """Batched fast DMAC gain: warm Hewer steps, Lyapunov certificate, SDA fallback (dmac.md §11).

    Works on a whole BATCH (leading axis) and is meant to be called once per step inside
    ``lax.scan`` (not under ``vmap``: the fallbacks are compacted across the batch, which needs
    to see the batch). Per case:

    1. DC gain g and the sign guard;
    2. warm start from the carried gain; negate its K_q if sign(g) changed since that gain was
       certified (the old gain then cannot stabilize, the negated one is the natural guess);
    3. ``steps`` Hewer (Newton–Kleinman) steps: Stein X - F^T X F = Q + K^T R K with
       F = Aa - Ba K, then K = (R + Ba^T X Ba)^-1 Ba^T X Aa;
    4. certified iff X > 0 and X - F^T X F > 0 for the new gain (Lyapunov), the last relative
       gain step < ``step_tol`` and the relative residual < ``res_tol``;
    5. uncertified cases that started from a stabilizing gain: up to ``extra_rounds`` more
       rounds of ``steps`` steps, from where they stopped (the rounds run on the whole batch,
       inside one ``lax.while_loop`` with the first, so the Hewer kernels are compiled once;
       they are needed in ~3 % of the steps of a campaign, mostly during the RLS transient);
    6. accept if certified, the guard passes, ||X||_F < 1e8 and max|K| < 1e6;
    7. cases still uncertified (guard passing) go to :func:`dmac_gain` (SDA-30 with the
       acceptance test of dmac.md §5) on compacted chunks of ``fallback_size``.

    Parameters
    ----------
    Theta : array, shape (N, n_xi, n_reg)
        RLS estimates.
    C : array
        As in :func:`dmac_gain` (shared by the batch); concrete (not traced): its entries are
        built into the kernels as constants.
    Q, R : arrays
        As in :func:`dmac_gain`, shared by the batch, or per case with a leading batch axis
        (Q: (N, n_xi + 1, n_xi + 1), R: (N, 1, 1)).
    K_prev : array, shape (N, 1, n_xi + 1)
        Last accepted gains, DMAC sign (zeros before the first acceptance).
    g_prev : array, shape (N,)
        DC gain at which ``K_prev`` was accepted (NaN before the first acceptance).
    n_xi, iters : int, static
        As in :func:`dmac_gain`.
    sign_guard : bool
        Known-sign guard (a Python bool or a traced bool / per-case bool array).
    steps, extra_rounds, fallback_size : int, static
        Hewer steps per round, more rounds for the converging cases, and the chunk size of the
        compacted SDA fallback.
    step_tol, res_tol : float
        Certification thresholds of step 4.

    Returns
    -------
    result : GainResult
        Batched; ``certificate`` is 0 where the Lyapunov certificate held, else SDA's ||A_k||_F.
    g_ref : jax.Array, shape (N,)
        DC gain belonging to the returned gain (g where accepted, else ``g_prev``): carry it.
    """
    Theta = jnp.asarray(Theta, dtype=jnp.float64)
    K_prev = jnp.asarray(K_prev, dtype=jnp.float64)
    g_prev = jnp.asarray(g_prev, dtype=jnp.float64)
    N = Theta.shape[0]
    n = n_xi + 1
    if n_xi != 3:
        raise NotImplementedError("hewer_gain: the batch-last kernels are written for n_xi = 3")
    if isinstance(C, jax.core.Tracer):
        raise TypeError("hewer_gain: C must be concrete (its entries are built into the kernels)")
    C_np = np.asarray(C, dtype=np.float64).reshape(1, n_xi)
    C = jnp.asarray(C_np)
    # shared (n, n) / (1, 1) weights, or per case with a leading batch axis
    Q = jnp.broadcast_to(jnp.asarray(Q, dtype=jnp.float64), (N, n, n))
    R = jnp.asarray(R, dtype=jnp.float64)
    R = jnp.broadcast_to(R if R.ndim == 3 else _as2d(R), (N, 1, 1))
    guard_flag = jnp.broadcast_to(jnp.asarray(sign_guard), (N,))

    # 1.-2. DC gain, warm start (sign flip of K_q); the augmentation is built in the kernels
    Th = jnp.moveaxis(Theta, 0, -1)  # (n_xi, n_reg, N)
    A, B = Th[:, :n_xi], Th[:, n_xi]
    g = _bl_dc_gain(A, B, C)
    flip = jnp.isfinite(g_prev) & jnp.isfinite(g) & (jnp.sign(g) * jnp.sign(g_prev) < 0)
    K0 = -jnp.moveaxis(K_prev.reshape(N, n), 0, -1)  # (n, N), LQR sign
    K0 = K0.at[n_xi].multiply(jnp.where(flip, -1.0, 1.0))
    guard_ok = jnp.logical_or(~guard_flag, jnp.isfinite(g) & (g < 0.0))
    Qb, Rb = jnp.moveaxis(Q, 0, -1), R.reshape(N)

    # 3.-5. rounds of Hewer steps with the certificate: the first for the whole batch, more
    # where a stabilizing start has not yet converged
    def round_(state):
        i, hc, more = state
        new = _bl_hewer(A, B, C_np, Qb, Rb, hc.K_lqr, steps, step_tol, res_tol)
        # the start's stability is the first round's (the warm start's) property
        new = new._replace(start_stable=jnp.where(i == 0, new.start_stable, hc.start_stable))
        hc = jax.tree_util.tree_map(lambda a, b: jnp.where(more, a, b), new, hc)
        return i + 1, hc, guard_ok & ~hc.certified & hc.start_stable

    def again(state):
        i, _, more = state
        return (i == 0) | ((i <= extra_rounds) & jnp.any(more))

    hc0 = _HewerCase(K0, jnp.zeros((n, n, N)), jnp.zeros(N, bool), jnp.zeros(N, bool),
                     jnp.full(N, jnp.inf))
    _, hc, _ = lax.while_loop(again, round_, (jnp.asarray(0), hc0, jnp.ones(N, bool)))

    # 6. acceptance
    K_new = -jnp.moveaxis(hc.K_lqr, -1, 0).reshape(N, 1, n)
    x_norm = _bl_fro(hc.X)
    caps = (x_norm < X_NORM_CAP) & (jnp.max(jnp.abs(K_new), axis=(1, 2)) < K_MAX_CAP)
    accepted = hc.certified & guard_ok & caps
    K = jnp.where(accepted[:, None, None], K_new, K_prev)
    result = GainResult(K, accepted, g, x_norm, hc.residual, jnp.zeros(N))

    # 7. SDA-30 with the full acceptance test where no certificate was obtained.
    fallback = guard_ok & ~hc.certified

    def sda(Th, q, r, Kp, gf):
        return jax.vmap(
            lambda t, q_, r_, k, s: dmac_gain(t, C, q_, r_, k, n_xi=n_xi, sign_guard=s,
                                              iters=iters)
        )(Th, q, r, Kp, gf)

    result = _compact_map(fallback, sda, fallback_size, (Theta, Q, R, K_prev, guard_flag),
                          result)
    g_ref = jnp.where(result.accepted, result.dc_gain, g_prev)
    return result, g_ref
