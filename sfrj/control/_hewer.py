"""The batched fast DMAC gain: warm Hewer (Newton-Kleinman) steps with a Lyapunov certificate
and an SDA-30 fallback (docs/controller.md §11), on entry lists.

:func:`hewer_gain` works on a whole BATCH (leading axis) and is called once per step inside
``lax.scan``, not under ``vmap`` (its fallback is compacted across the batch). Everything else in
this module is the entry-list algebra it is written in (private). Its slow twin is
:func:`sfrj.control.lqi.dmac_gain` (SDA-30 with the acceptance test) on every case; the
equivalence is tested in tests/test_perf_equivalence.py and tests/test_control.py. With
``output_lags`` / ``input_lags`` it computes the gain of the realization of a lagged increment
model (docs/controller.md §13.4; tests/test_dmac_lag.py).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .lqi import (
    K_MAX_CAP,
    X_NORM_CAP,
    GainResult,
    _as2d,
    dmac_gain,
    lagged_dims,
    lagged_output_map,
    lagged_realization,
)

#: the largest realized state dimension n_z = 3 n_y + n_u - 1 (docs/controller.md §13.4) that
#: :func:`hewer_gain` builds its entry-list kernels for: the Stein coefficients alone are
#: O(n^4) entries (n = n_z + 1), and a loop's compile time grows with them (measured, 4 cases x
#: 60 steps, 2 shared cores: n_z = 3: 10 s, 6: 15-17 s, 7: 23 s, 8: 59 s (loaded), 11: 59 s
#: (loaded); docs/controller.md §13.4); beyond it use gain='sda'
HEWER_MAX_NZ = 8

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


def _stein_rows(F, M):
    """Rows [coefficients of the unknowns x_ab (a <= b), right-hand side] of the symmetric Stein
    system X - F^T X F = M, one per equation (i, j), i <= j (entry lists)."""
    pairs = _stein_index(len(F))
    rows = []
    for r, (i, j) in enumerate(pairs):  # equation (i, j)
        row = []
        for c, (a, b) in enumerate(pairs):  # coefficient of x_ab in (F^T X F)_ij
            coef = (_mul(F[a][i], F[a][j]) if a == b
                    else _add(_mul(F[a][i], F[b][j]), _mul(F[b][i], F[a][j])))
            row.append(_sub(1.0, coef) if r == c else _sub(0.0, coef))
        row.append(M[i][j])
        rows.append(row)
    return pairs, rows


def _batched_solve(Aug):
    """Solve each case's system by Gaussian elimination with partial pivoting: Aug (N, m, m+1)
    [matrix, right-hand side] -> x (N, m).

    Array ops inside ``lax.fori_loop`` (rolled: the trace and compile time do not grow with m),
    one independent elimination per case, no LAPACK custom call: ``jnp.linalg.solve`` (a batched
    getrf) inside the loop's ``lax.scan`` / ``lax.while_loop`` hung the CPU backend at 40 cases
    (no thread made progress) while 4 cases ran, so it is not used here.
    """
    N, m = Aug.shape[0], Aug.shape[1]
    rows = jnp.arange(m)
    cases = jnp.arange(N)

    def eliminate(k, Aug):
        col = jnp.abs(Aug[:, :, k])
        p = jnp.argmax(jnp.where(rows[None, :] >= k, col, -1.0), axis=1)  # (N,) pivot row
        row_k, row_p = Aug[:, k], Aug[cases, p]
        Aug = Aug.at[cases, p].set(row_k).at[:, k].set(row_p)  # swap rows k and p
        f = jnp.where(rows[None, :] > k, Aug[:, :, k] / Aug[:, k, k][:, None], 0.0)
        return Aug - f[:, :, None] * Aug[:, k][:, None, :]

    Aug = lax.fori_loop(0, m, eliminate, Aug)

    def substitute(i, x):
        k = m - 1 - i
        r = Aug[:, k, m] - jnp.sum(Aug[:, k, :m] * x, axis=1)  # x_j = 0 for j <= k yet
        return x.at[:, k].set(r / Aug[:, k, k])

    return lax.fori_loop(0, m, substitute, jnp.zeros((N, m)))


def _el_stein_dense(F, M, N):
    """:func:`_el_stein` with the n(n+1)/2 system solved by Gaussian elimination with partial
    pivoting in a rolled loop (:func:`_batched_solve`, one per case) instead of the unrolled one:
    for the lagged realizations (n up to 16), whose unrolled elimination's trace and compile
    time grow with the cube of n(n+1)/2 (docs/controller.md §13.4). The coefficients are built
    from the entry lists as there, so the structural zeros still drop out of their products."""
    pairs, rows = _stein_rows(F, M)
    m = len(pairs)
    S = _el_stack([r[:m] + [r[m]] for r in rows], N)  # (m, m + 1, N): [coefficients, rhs]
    x = _batched_solve(jnp.moveaxis(S, -1, 0))
    X = [[None] * len(F) for _ in F]
    for k, (a, b) in enumerate(pairs):
        X[a][b] = X[b][a] = x[:, k]
    return X


def _el_stein(F, M):
    """Symmetric X with X - F^T X F = M: the n(n+1)/2 system (10 x 10 for n = 4) by Gaussian
    elimination without pivoting and back substitution (docs/controller.md §11). A bad pivot gives a
    non-finite or wrong X, which the a-posteriori certificate of :func:`_el_hewer` rejects (the
    case then goes to SDA)."""
    pairs, rows = _stein_rows(F, M)
    m = len(pairs)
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


def _lagged_lists(Th, C, n_y, n_u):
    """Entry lists of Aa = [[A_ss, 0], [-C_ss, 1]], Ba = [B_ss; 0] of the lagged realization
    (:func:`sfrj.control.lqi.lagged_realization`) from batch-last Th (3, n_reg, N) and a
    concrete C (1, 3): the shift rows' zeros and ones, C and the augmentation are Python
    constants (they drop out at trace time)."""
    n_xi = Th.shape[0]
    n_z = lagged_dims(n_xi, n_y, n_u)
    nb = n_xi * n_y
    c = np.asarray(C, dtype=float).reshape(n_xi)
    Aa = [[Th[r, j] for j in range(nb)] + [Th[r, nb + j] for j in range(1, n_u)] + [0.0]
          for r in range(n_xi)]
    for i in range(1, n_y):  # dxi_{k-i} <- dxi_{k-i+1}
        for r in range(n_xi):
            row = [0.0] * (n_z + 1)
            row[n_xi * (i - 1) + r] = 1.0
            Aa.append(row)
    for j in range(1, n_u):  # du_{k-j} <- du_{k-j+1} (j = 1: the input, in Ba)
        row = [0.0] * (n_z + 1)
        if j >= 2:
            row[nb + j - 2] = 1.0
        Aa.append(row)
    Aa.append([-float(v) for v in c] + [0.0] * (n_z - n_xi) + [1.0])
    b = ([Th[r, nb] for r in range(n_xi)] + [0.0] * (nb - n_xi)
         + ([1.0] + [0.0] * (n_u - 2) if n_u > 1 else []) + [0.0])
    return Aa, b


def _el_hewer(Aa, b, Q, R, K, steps, step_tol, res_tol, dense_stein=False):
    """``steps`` >= 1 Hewer (Newton-Kleinman) steps from K (LQR sign) and the certificate of
    docs/controller.md §11 step 4, on entry lists: Aa (n x n), b (n), Q (n x n), R (N,), K (n);
    ``dense_stein``: the Stein systems by :func:`_el_stein_dense` (the lagged realizations)."""
    fence = lax.optimization_barrier  # keeps XLA from re-fusing (and recomputing) each stage
    n, N = len(b), R.shape[0]
    for s in range(steps):  # static and small: unrolled
        K_old = K
        F = _el_closed_loop(Aa, b, K)
        M = [[_add(Q[i][j], R * K[i] * K[j]) for j in range(n)] for i in range(n)]
        X = fence(_el_stein_dense(F, M, N) if dense_stein else _el_stein(F, M))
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
    output_lags: int = 1,
    input_lags: int = 1,
):
    """Batched fast DMAC gain: warm Hewer steps, Lyapunov certificate, SDA fallback (docs/controller.md §11).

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
       acceptance test of docs/controller.md §5) on compacted chunks of ``fallback_size``.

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
    output_lags, input_lags : int, static
        n_y, n_u of a lagged increment model (docs/controller.md §13.4): Theta = [A_0 ..
        A_{n_y-1}, B_0 .. B_{n_u-1} (, c)], the gain that of its realization on
        z = [dxi_k; ..; dxi_{k-n_y+1}; du_{k-1}; ..; du_{k-n_u+1}] (n_z = 3 n_y + n_u - 1 <=
        :data:`HEWER_MAX_NZ`), K_prev (N, 1, n_z + 1), Q (n_z + 1) square and diagonal (only
        its diagonal is read); the DC gain C (I - sum A_i)^-1 sum B_j. 1, 1: the model [A B].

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
    lagged = output_lags > 1 or input_lags > 1
    n_z = lagged_dims(n_xi, output_lags, input_lags)
    n = n_z + 1
    if n_xi != 3:
        raise NotImplementedError("hewer_gain: the batch-last kernels are written for n_xi = 3")
    if n_z > HEWER_MAX_NZ:
        raise ValueError(f"hewer_gain: a realized state of n_z = {n_z} > {HEWER_MAX_NZ} states "
                         "(3 output_lags + input_lags - 1) is beyond the entry-list kernels; "
                         "use gain='sda'")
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
    if lagged:  # the DC gain of the realization: C (I - sum A_i)^-1 sum B_j
        nb = n_xi * output_lags
        A = _add(*[Th[:, n_xi * i:n_xi * (i + 1)] for i in range(output_lags)])
        B = _add(*[Th[:, nb + j] for j in range(input_lags)])
    else:
        A, B = Th[:, :n_xi], Th[:, n_xi]
    g = _bl_dc_gain(A, B, C)
    flip = jnp.isfinite(g_prev) & jnp.isfinite(g) & (jnp.sign(g) * jnp.sign(g_prev) < 0)
    K0 = -jnp.moveaxis(K_prev.reshape(N, n), 0, -1)  # (n, N), LQR sign
    K0 = K0.at[n_z].multiply(jnp.where(flip, -1.0, 1.0))
    guard_ok = jnp.logical_or(~guard_flag, jnp.isfinite(g) & (g < 0.0))
    Qb, Rb = jnp.moveaxis(Q, 0, -1), R.reshape(N)

    # 3.-5. rounds of Hewer steps with the certificate: the first for the whole batch, more
    # where a stabilizing start has not yet converged
    def round_(state):
        i, hc, more = state
        if lagged:
            Aa, b = _lagged_lists(Th, C_np, output_lags, input_lags)
            Ql = [[Qb[i, i] if i == j else 0.0 for j in range(n)] for i in range(n)]
            new = _el_hewer(Aa, b, Ql, Rb, [hc.K_lqr[i] for i in range(n)], steps, step_tol,
                            res_tol, dense_stein=True)
        else:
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

    # 7. SDA-30 with the full acceptance test where no certificate was obtained (lagged: on
    # the realized [A_ss B_ss], C_ss, n_xi = n_z).
    fallback = guard_ok & ~hc.certified
    if lagged:
        C_sda = lagged_output_map(C, output_lags, input_lags)

        def realized(t):
            A_ss, B_ss = lagged_realization(t, output_lags, input_lags, n_xi)
            return jnp.concatenate([A_ss, B_ss], axis=1)
    else:
        C_sda = C

        def realized(t):
            return t

    def sda(Th, q, r, Kp, gf):
        return jax.vmap(
            lambda t, q_, r_, k, s: dmac_gain(realized(t), C_sda, q_, r_, k, n_xi=n_z,
                                              sign_guard=s, iters=iters)
        )(Th, q, r, Kp, gf)

    result = _compact_map(fallback, sda, fallback_size, (Theta, Q, R, K_prev, guard_flag),
                          result)
    g_ref = jnp.where(result.accepted, result.dc_gain, g_prev)
    return result, g_ref
