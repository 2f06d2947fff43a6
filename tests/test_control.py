"""Tests of sfrj.control: every fast path against its slow twin (style.md habit 6).

References: ``control.dlqr(..., integral_action=-C)`` and ``scipy.linalg.solve_discrete_are``
(host, float64; without slycot, python-control's dare also calls scipy), a long-double Newton
refinement for the ill-conditioned cases, and the batch weighted least-squares minimizer of the
paper's Proposition for the RLS.
"""

from __future__ import annotations

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import sfrj  # noqa: F401  (enables float64)
from sfrj.control import (
    CERT_TOL,
    GainResult,
    dare_residual,
    dc_gain,
    dmac_gain,
    hewer_gain,
    lqi_augment,
    lqi_gain,
    lqr_gain_from_X,
    rls_init,
    rls_update,
    sda_dare,
)

C = np.array([[0.0, 0.0, 1.0]])
Q4 = np.eye(4)
R1 = np.eye(1)


# ------------------------------------------------------------------------------------------
# Generators of DMAC-shaped systems (A 3x3, B 3x1), seeded
# ------------------------------------------------------------------------------------------


def _rand_A(rng, rho):
    M = rng.standard_normal((3, 3))
    return M * rho / np.max(np.abs(np.linalg.eigvals(M)))


def fam_generic(rng, N, rho_max=1.2):
    """Random A with spectral radius in [0, rho_max], random B (almost surely stabilizable)."""
    return [
        (_rand_A(rng, rng.uniform(0.0, rho_max)), rng.standard_normal((3, 1))) for _ in range(N)
    ]


def fam_near_unit(rng, N, lo, hi):
    """One eigenvalue 1 - delta, delta log-uniform in [lo, hi]; the others in (-0.9, 0.9)."""
    out = []
    for _ in range(N):
        d = 10 ** rng.uniform(np.log10(lo), np.log10(hi))
        V = rng.standard_normal((3, 3))
        lam = np.diag([1.0 - d, rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9)])
        out.append((V @ lam @ np.linalg.inv(V), rng.standard_normal((3, 1))))
    return out


def _with_dc(rng, N, draw_g):
    """Stable A (spectral radius < 0.95) and B = (I - A) w with w = [w1, w2, g], g drawn by
    ``draw_g(rng)``: so C (I-A)^-1 B = C w = g exactly (in exact arithmetic)."""
    out = []
    for _ in range(N):
        A = _rand_A(rng, rng.uniform(0.0, 0.95))
        g = draw_g(rng)
        w = np.array([[rng.standard_normal()], [rng.standard_normal()], [g]])
        out.append((A, (np.eye(3) - A) @ w))
    return out


def fam_small_dc(rng, N, lo, hi):
    """DC gain g = C (I-A)^-1 B of magnitude log-uniform in [lo, hi], random sign."""
    return _with_dc(rng, N, lambda rng: rng.choice([-1.0, 1.0])
                    * 10 ** rng.uniform(np.log10(lo), np.log10(hi)))


def fam_rank1(rng, N):
    """Theta after the first RLS step from Theta_0 = 0: rank 1 (docs/controller.md §5 item 2)."""
    out = []
    for _ in range(N):
        Th, P = rls_init()
        Th, _ = rls_update(Th, P, rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 3), 0.999)
        Th = np.asarray(Th)
        out.append((Th[:, :3], Th[:, 3:4]))
    return out


def fam_static(rng, N):
    """Static plant A = 0 (the SFRJ surrogate is quasi-static)."""
    return [(np.zeros((3, 3)), rng.standard_normal((3, 1))) for _ in range(N)]


def _stack(systems):
    return np.stack([s[0] for s in systems]), np.stack([s[1] for s in systems])


def _augment_np(A, B):
    Aa = np.block([[A, np.zeros((3, 1))], [-C, np.ones((1, 1))]])
    Ba = np.vstack([B, np.zeros((1, 1))])
    return Aa, Ba


def _references(A, B):
    """(K from scipy's DARE in the DMAC sign, K from -control.dlqr, X from scipy)."""
    Aa, Ba = _augment_np(A, B)
    X = sla.solve_discrete_are(Aa, Ba, Q4, R1)
    K_scipy = -np.linalg.solve(R1 + Ba.T @ X @ Ba, Ba.T @ X @ Aa)
    K_dlqr = -control.dlqr(A, B, Q4, R1, integral_action=-C)[0]
    return K_scipy, np.asarray(K_dlqr), X


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


_lqi_batch = jax.jit(jax.vmap(lambda A, B: lqi_gain(A, B, C, Q4, R1)))
# Single-system dmac_gain, compiled (eager lax.scan calls are slow).
_gain1 = jax.jit(dmac_gain, static_argnames=("n_xi", "sign_guard", "iters"))
_dmac_batch = jax.jit(jax.vmap(lambda Th, Kp: dmac_gain(Th, C, Q4, R1, Kp)))


def _sda_aug(A, B):
    Aa, Ba = lqi_augment(A, B, C)
    X, cert = sda_dare(Aa, Ba, Q4, R1)
    return X, cert, dare_residual(Aa, Ba, Q4, R1, X)


def _res_aug(A, B, X):
    Aa, Ba = lqi_augment(A, B, C)
    return dare_residual(Aa, Ba, Q4, R1, X)


# Batched, compiled once: eager per-system calls of a lax.scan are ~100x slower.
_sda_batch = jax.jit(jax.vmap(_sda_aug))
_res_batch = jax.jit(jax.vmap(_res_aug))


# ------------------------------------------------------------------------------------------
# LQI gain vs control.dlqr and scipy
# ------------------------------------------------------------------------------------------


def test_lqi_gain_matches_dlqr_and_scipy():
    rng = np.random.default_rng(20260101)
    families = {
        "generic": fam_generic(rng, 200),
        "near_unit": fam_near_unit(rng, 100, 1e-3, 1e-1),
        "small_dc": fam_small_dc(rng, 100, 1e-2, 1e-1),
        "rank1": fam_rank1(rng, 100),
        "static": fam_static(rng, 100),
    }
    n_well, n_ill = 0, 0
    well_per_family = {}
    for name, systems in families.items():
        As, Bs = _stack(systems)
        K = np.asarray(_lqi_batch(As, Bs))
        res_sda = np.asarray(_sda_batch(As, Bs)[2])
        well_per_family[name] = 0
        for i, (A, B) in enumerate(systems):
            K_s, K_d, X_s = _references(A, B)
            # python-control builds [[A, 0], [C_int, I]]: with C_int = -C it is our
            # augmentation, and its dare is scipy's here, so the two agree to round-off.
            assert _rel(K_d, K_s) < 1e-12, (name, i)
            x_norm = np.linalg.norm(X_s)
            if x_norm <= 1e3:
                # Well conditioned (||X||_F <= 1e3; the gain's condition number grows like
                # ||X||, docs/controller.md §5.3): both references and SDA-30 agree to 1e-8 relative.
                # Observed: 526 of 600 systems, max 7e-12; 1e-8 is the contract.
                assert _rel(K[i], K_s) < 1e-8, (name, i, _rel(K[i], K_s))
                assert _rel(K[i], K_d) < 1e-8, (name, i)
                n_well += 1
                well_per_family[name] += 1
            else:
                # Ill conditioned (||X||_F up to ~1e6 here): agreement limited by conditioning,
                # observed err/||X||_F <= 6e-12 on 3000 systems. SDA's residual must pass the
                # acceptance threshold 1e-8 (docs/controller.md §5); it is not always at round-off: for a
                # strongly non-normal A (cond(Aa) ~ 1e5) SDA-30 converged to 6e-10 where scipy
                # reached 2e-12. The long-double test below arbitrates the gains.
                assert res_sda[i] < 1e-8, (name, i, res_sda[i])
                assert _rel(K[i], K_s) < 1e-10 * x_norm, (name, i)
                n_ill += 1
    # The 1e-8 claim must hold on >= 500 systems, near-marginal families included.
    assert n_well >= 500, (n_well, n_ill, well_per_family)
    for name in ("near_unit", "small_dc", "rank1", "static"):
        assert well_per_family[name] >= 50, well_per_family


def _ld_solve(M, b):
    """Gaussian elimination with partial pivoting in long double (numpy has no LD linalg)."""
    M = M.astype(np.longdouble).copy()
    b = b.astype(np.longdouble).copy()
    n = M.shape[0]
    for k in range(n):
        p = k + int(np.argmax(np.abs(M[k:, k])))
        M[[k, p]] = M[[p, k]]
        b[[k, p]] = b[[p, k]]
        f = M[k + 1 :, k] / M[k, k]
        M[k + 1 :] -= np.outer(f, M[k])
        b[k + 1 :] -= np.outer(f, b[k]) if b.ndim == 2 else f * b[k]
    x = np.zeros_like(b)
    for k in range(n - 1, -1, -1):
        x[k] = (b[k] - M[k, k + 1 :] @ x[k + 1 :]) / M[k, k]
    return x


def _ld_reference_gain(A, B, X0, steps=3):
    """DMAC gain from Newton–Kleinman refinement of X0 in 80-bit long double."""
    Aa, Ba = (m.astype(np.longdouble) for m in _augment_np(A, B))
    Q, R, X = Q4.astype(np.longdouble), R1.astype(np.longdouble), X0.astype(np.longdouble)
    n = Aa.shape[0]
    for _ in range(steps):
        K = _ld_solve(R + Ba.T @ X @ Ba, Ba.T @ X @ Aa)
        F = Aa - Ba @ K
        X = _ld_solve(
            np.eye(n * n, dtype=np.longdouble) - np.kron(F.T, F.T), (Q + K.T @ R @ K).reshape(-1)
        ).reshape(n, n)
        X = (X + X.T) / 2
    return -np.asarray(_ld_solve(R + Ba.T @ X @ Ba, Ba.T @ X @ Aa), dtype=np.float64)


def test_ill_conditioned_near_marginal_residuals_and_long_double():
    """Near-marginal systems where scipy itself is inaccurate (docs/controller.md §6.2)."""
    rng = np.random.default_rng(7)
    systems = fam_near_unit(rng, 100, 1e-6, 1e-3) + fam_small_dc(rng, 100, 1e-4, 1e-2)
    As, Bs = _stack(systems)
    K = np.asarray(_lqi_batch(As, Bs))
    res_sda = np.asarray(_sda_batch(As, Bs)[2])
    refs = [_references(A, B) for A, B in systems]
    res_scipy = np.asarray(_res_batch(As, Bs, np.stack([r[2] for r in refs])))
    err_sda, err_scipy = [], []
    use_ld = np.finfo(np.longdouble).eps < 1e-18  # 80-bit on x86; plain double elsewhere
    for i, (A, B) in enumerate(systems):
        K_s, _, X_s = refs[i]
        x_norm = np.linalg.norm(X_s)
        # Gains agree only to the conditioning: err <= 1e-10 ||X||_F (observed <= 6e-12).
        assert _rel(K[i], K_s) < 1e-10 * x_norm, (i, _rel(K[i], K_s), x_norm)
        if use_ld and _rel(K[i], K_s) > 1e-9:
            K_ld = _ld_reference_gain(A, B, X_s)
            err_sda.append(_rel(K[i], K_ld))
            err_scipy.append(_rel(K_s, K_ld))
    # SDA residuals pass the acceptance threshold 1e-8 of docs/controller.md §5 (observed here: max
    # 3.5e-12, median 1e-15; up to ~3e-9 occurs only near ||X|| ~ 1e8, which the cap rejects).
    assert np.all(res_sda < 1e-8), res_sda.max()
    # SDA's residual is <= scipy's in most cases (docs/controller.md §6.2: 93-99 %); 75 % leaves margin.
    assert np.mean(res_sda <= res_scipy * 1.0000001) >= 0.75, np.mean(res_sda <= res_scipy)
    if use_ld:
        assert len(err_sda) >= 10  # there are disagreements to arbitrate
        # Against the long-double reference SDA is the more accurate one: median error at
        # least 3x smaller than scipy's (observed 23x; SDA closer in 40 of 40).
        assert np.median(err_sda) * 3 < np.median(err_scipy), (
            np.median(err_sda),
            np.median(err_scipy),
        )


def test_lqi_gain_single_and_augmentation():
    rng = np.random.default_rng(3)
    A, B = fam_generic(rng, 1)[0]
    Aa, Ba = lqi_augment(A, B, C)
    np.testing.assert_array_equal(np.asarray(Aa), _augment_np(A, B)[0])  # exact construction
    np.testing.assert_array_equal(np.asarray(Ba), _augment_np(A, B)[1])
    K = np.asarray(lqi_gain(A, B, C, Q4, 1.0))  # scalar R accepted
    K_s, _, X_s = _references(A, B)
    assert K.shape == (1, 4)
    assert _rel(K, K_s) < 1e-10  # generic system, ||X|| ~ 10: round-off level
    # lqr_gain_from_X has the textbook sign.
    assert _rel(-np.asarray(lqr_gain_from_X(Aa, Ba, R1, X_s)), K_s) < 1e-13  # same formula


# ------------------------------------------------------------------------------------------
# Acceptance test on unstabilizable families (docs/controller.md §6.2)
# ------------------------------------------------------------------------------------------


def _unstab_B_zero(rng, N):
    return [(_rand_A(rng, rng.uniform(0.0, 1.2)), np.zeros((3, 1))) for _ in range(N)]


def _unstab_zero_dc(rng, N):
    """C (I-A)^-1 B = 0: the integrator mode (z = 1) is uncontrollable."""
    return _with_dc(rng, N, lambda rng: 0.0)


def _unstab_eig_12(rng, N):
    """Eigenvalue 1.2 with B in the span of the other two eigenvectors: uncontrollable."""
    out = []
    for _ in range(N):
        V = rng.standard_normal((3, 3))
        lam = np.diag([1.2, rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9)])
        A = V @ lam @ np.linalg.inv(V)
        B = V[:, 1:] @ rng.standard_normal((2, 1))
        out.append((A, B))
    return out


@pytest.mark.parametrize("family", [_unstab_B_zero, _unstab_zero_dc, _unstab_eig_12])
def test_unstabilizable_rejected(family):
    rng = np.random.default_rng(11)
    systems = family(rng, 200)
    As, Bs = _stack(systems)
    Theta = np.concatenate([As, Bs], axis=2)
    K_prev = rng.standard_normal((200, 1, 4))
    out = _dmac_batch(Theta, K_prev)
    assert not np.any(np.asarray(out.accepted))  # 0/200 accepted (docs/controller.md §6.2 table)
    np.testing.assert_array_equal(np.asarray(out.K), K_prev)  # exact: K stays K_prev


# ------------------------------------------------------------------------------------------
# dmac_gain: acceptance, guard, affine column, DC gain, degenerate inputs
# ------------------------------------------------------------------------------------------


def test_dmac_gain_accepts_stabilizable_and_matches_lqi_gain():
    rng = np.random.default_rng(5)
    systems = fam_generic(rng, 50) + fam_rank1(rng, 50) + fam_static(rng, 20)
    As, Bs = _stack(systems)
    out = _dmac_batch(np.concatenate([As, Bs], axis=2), np.zeros((len(systems), 1, 4)))
    assert isinstance(out, GainResult)
    assert np.all(np.asarray(out.accepted))
    assert np.all(np.asarray(out.certificate) < CERT_TOL)
    # Same computation as lqi_gain: identical up to XLA fusion differences.
    np.testing.assert_allclose(np.asarray(out.K), np.asarray(_lqi_batch(As, Bs)), rtol=1e-12)


def test_sign_guard():
    rng = np.random.default_rng(9)
    A = _rand_A(rng, 0.5)
    for g in (0.05, -0.05):
        B = (np.eye(3) - A) @ np.array([[0.3], [-0.2], [g]])
        Theta = np.concatenate([A, B], axis=1)
        K_prev = np.full((1, 4), 7.0)
        plain = _gain1(Theta, C, Q4, R1, K_prev)
        guarded = _gain1(Theta, C, Q4, R1, K_prev, sign_guard=True)
        assert abs(float(plain.dc_gain) - g) < 1e-12  # B built so that g is exact
        assert bool(plain.accepted)  # stabilizable either sign
        assert bool(guarded.accepted) == (g < 0)  # guard: dT/du < 0 is known
        if g > 0:
            np.testing.assert_array_equal(np.asarray(guarded.K), K_prev)
        else:
            np.testing.assert_array_equal(np.asarray(guarded.K), np.asarray(plain.K))
        # Optimal integral gain sign = sign(g) (docs/controller.md §5 item 3).
        assert np.sign(float(plain.K[0, 3])) == np.sign(g)


def test_sign_guard_traced_under_vmap():
    rng = np.random.default_rng(10)
    A = _rand_A(rng, 0.5)
    B = (np.eye(3) - A) @ np.array([[0.3], [-0.2], [0.05]])
    Theta = np.concatenate([A, B], axis=1)
    f = jax.vmap(lambda s: dmac_gain(Theta, C, Q4, R1, jnp.zeros((1, 4)), sign_guard=s))
    acc = np.asarray(f(jnp.array([False, True])).accepted)
    np.testing.assert_array_equal(acc, [True, False])  # a per-case (traced) flag also works


def test_affine_column_ignored():
    rng = np.random.default_rng(12)
    A, B = fam_generic(rng, 1)[0]
    Th4 = np.concatenate([A, B], axis=1)
    Th5 = np.concatenate([Th4, rng.standard_normal((3, 1))], axis=1)
    r4 = _gain1(Th4, C, Q4, R1, np.zeros((1, 4)))
    r5 = _gain1(Th5, C, Q4, R1, np.zeros((1, 4)))
    np.testing.assert_array_equal(np.asarray(r5.K), np.asarray(r4.K))  # same arithmetic


def test_dc_gain_and_degenerate_inputs():
    rng = np.random.default_rng(13)
    for A, B in fam_generic(rng, 20, rho_max=0.9):
        g_ref = (C @ np.linalg.solve(np.eye(3) - A, B)).item()
        # Well-conditioned I - A (rho(A) <= 0.9): determinant ratio vs LU solve, round-off.
        assert abs(float(dc_gain(A, B, C)) - g_ref) <= 1e-12 * max(1.0, abs(g_ref))
    # I - A exactly singular: NaN, no exception; the gain is rejected.
    B = np.array([[1.0], [2.0], [3.0]])
    assert np.isnan(float(dc_gain(np.eye(3), B, C)))
    K_prev = np.ones((1, 4))
    r = _gain1(np.concatenate([np.eye(3), B], axis=1), C, Q4, R1, K_prev)
    assert not bool(r.accepted)  # A = I with one input: eigenvalue 1 uncontrollable
    np.testing.assert_array_equal(np.asarray(r.K), K_prev)
    # Non-finite Theta: rejected, K_prev kept.
    r = _gain1(np.full((3, 4), np.nan), C, Q4, R1, K_prev)
    assert not bool(r.accepted)
    np.testing.assert_array_equal(np.asarray(r.K), K_prev)
    # Theta = 0 (k = 0): B = 0, unstabilizable, rejected.
    r = _gain1(np.zeros((3, 4)), C, Q4, R1, np.zeros((1, 4)))
    assert not bool(r.accepted)


# ------------------------------------------------------------------------------------------
# RLS recursion vs the batch weighted least-squares minimizer (paper, Proposition)
# ------------------------------------------------------------------------------------------


def _batch_wls(phis, xis, lam, R_theta, Theta0):
    """argmin sum_i lam^(k-i) ||xi_i - Theta phi_{i-1}||^2
    + lam^k tr((Theta - Theta0) R_theta (Theta - Theta0)^T), closed form (normal equations)."""
    k, n_reg = phis.shape
    w = lam ** np.arange(k - 1, -1, -1, dtype=float)  # weight of sample i = 1..k is lam^(k-i)
    Phi = (phis * w[:, None]).T @ phis + lam**k * R_theta * np.eye(n_reg)
    Psi = (xis * w[:, None]).T @ phis + lam**k * R_theta * Theta0
    return np.linalg.solve(Phi.T, Psi.T).T, np.linalg.inv(Phi)


@pytest.mark.parametrize("lam", [0.99, 0.999, 1.0])
@pytest.mark.parametrize("n_reg", [4, 5])
def test_rls_equals_batch_wls(lam, n_reg):
    rng = np.random.default_rng(int(lam * 1000) + n_reg)
    R_theta, N = 1e2, 120
    Theta_true = rng.standard_normal((3, n_reg)) * 0.5
    phis = rng.uniform(-1, 1, (N, n_reg))
    if n_reg == 5:
        phis[:, 4] = 1.0  # affine regressor [xi; u; 1]
    xis = phis @ Theta_true.T + 0.05 * rng.standard_normal((N, 3))

    Theta, P = rls_init(3, n_reg, R_theta)
    np.testing.assert_array_equal(np.asarray(P), np.eye(n_reg) / R_theta)
    # A non-zero prior Theta_0 exercises the regularization term of J_k fully.
    Theta0 = rng.standard_normal((3, n_reg))
    Theta = jnp.asarray(Theta0)

    def step(carry, data):
        Th, Pc = rls_update(*carry, data[0], data[1], lam)
        return (Th, Pc), (Th, Pc)

    _, (Ths, Ps) = jax.lax.scan(step, (Theta, P), (jnp.asarray(phis), jnp.asarray(xis)))
    for k in (1, 2, 5, 30, N):
        Th_ref, P_ref = _batch_wls(phis[:k], xis[:k], lam, R_theta, Theta0)
        # Both are round-off accurate; cond(Phi) <= ~1e3 here, so 1e-9 relative has margin
        # (observed ~1e-14).
        assert _rel(np.asarray(Ths[k - 1]), Th_ref) < 1e-9, (
            k,
            _rel(np.asarray(Ths[k - 1]), Th_ref),
        )
        assert _rel(np.asarray(Ps[k - 1]), P_ref) < 1e-9, k
        np.testing.assert_array_equal(np.asarray(Ps[k - 1]), np.asarray(Ps[k - 1]).T)  # symmetric


# ------------------------------------------------------------------------------------------
# vmap == loop of single calls
# ------------------------------------------------------------------------------------------


def test_vmap_equals_loop():
    rng = np.random.default_rng(17)
    systems = (
        fam_generic(rng, 6)
        + fam_rank1(rng, 3)
        + fam_small_dc(rng, 3, 1e-3, 1e-2)
        + _unstab_B_zero(rng, 2)
        + _unstab_eig_12(rng, 2)
    )
    As, Bs = _stack(systems)
    Theta = np.concatenate([As, Bs], axis=2)
    K_prev = rng.standard_normal((len(systems), 1, 4))
    batched = _dmac_batch(Theta, K_prev)
    single = jax.jit(lambda Th, Kp: dmac_gain(Th, C, Q4, R1, Kp))
    for i in range(len(systems)):
        one = single(Theta[i], K_prev[i])
        for field in GainResult._fields:
            # Batched and unbatched LU/matmul kernels may round differently: 1e-12 relative;
            # residuals are ~1e-16 absolute, hence atol; non-finite certificates must match.
            np.testing.assert_allclose(
                np.asarray(getattr(batched, field)[i]),
                np.asarray(getattr(one, field)),
                rtol=1e-12,
                atol=1e-14,
                err_msg=field,
            )

    # RLS and the bare SDA too.
    P = np.stack([np.eye(4) / 1e2] * len(systems))
    phis, xis = rng.standard_normal((len(systems), 4)), rng.standard_normal((len(systems), 3))
    Tb, Pb = jax.vmap(rls_update, in_axes=(0, 0, 0, 0, None))(Theta, P, phis, xis, 0.999)
    for i in range(len(systems)):
        Ti, Pi = rls_update(Theta[i], P[i], phis[i], xis[i], 0.999)
        np.testing.assert_allclose(np.asarray(Tb[i]), np.asarray(Ti), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.asarray(Pb[i]), np.asarray(Pi), rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------------------------------------
# Fast path: warm Hewer + Lyapunov certificate + compacted SDA fallback vs SDA-30 everywhere
# ------------------------------------------------------------------------------------------


def _rls_sequences(seed, N, T, lam, noise, u_std):
    """Theta_k of open-loop RLS runs on random plants (static, stable, marginal, weak input)."""
    rng = np.random.default_rng(seed)
    A = np.zeros((N, 3, 3))
    for c in range(N):
        if c % 4:
            M = rng.standard_normal((3, 3))
            A[c] = M * rng.uniform(0.2, 1.05) / np.max(np.abs(np.linalg.eigvals(M)))
    B = rng.standard_normal((N, 3, 1)) * np.where(np.arange(N) % 4 == 3, 0.05, 1.0)[:, None, None]
    Th, P = jax.vmap(lambda _: rls_init())(jnp.arange(N))
    xi = rng.uniform(-0.5, 0.5, (N, 3))
    upd = jax.jit(jax.vmap(rls_update, in_axes=(0, 0, 0, 0, None)))
    out = []
    for _ in range(T):
        u = rng.standard_normal(N) * u_std
        xi_new = np.clip(
            np.einsum("nij,nj->ni", A, xi)
            + B[:, :, 0] * u[:, None]
            + noise * rng.standard_normal((N, 3)),
            -5,
            5,
        )
        Th, P = upd(Th, P, np.concatenate([xi, u[:, None]], axis=1), xi_new, lam)
        out.append(Th)
        xi = xi_new
    return jnp.stack(out)


@pytest.mark.parametrize("sign_guard", [False, True])
def test_hewer_matches_sda30_on_rls_sequences(sign_guard):
    Ths = jnp.concatenate(
        [
            _rls_sequences(1, 16, 100, 0.995, 1e-3, 1e-3),  # tiny excitation, near-marginal
            _rls_sequences(2, 16, 100, 0.999, 1e-1, 0.3),  # well excited
        ],
        axis=1,
    )
    N = Ths.shape[1]
    sda = jax.vmap(lambda t, k: dmac_gain(t, C, Q4, R1, k, sign_guard=sign_guard))

    def step_sda(K, th):
        r = sda(th, K)
        return r.K, r

    def step_hewer(carry, th):
        r, g = hewer_gain(th, C, Q4, R1, *carry, sign_guard=sign_guard)
        return (r.K, g), r

    ref = jax.jit(lambda T: jax.lax.scan(step_sda, jnp.zeros((N, 1, 4)), T)[1])(Ths)
    init = (jnp.zeros((N, 1, 4)), jnp.full(N, jnp.nan))
    fast = jax.jit(lambda T: jax.lax.scan(step_hewer, init, T)[1])(Ths)
    acc_ref, acc_fast = np.asarray(ref.accepted), np.asarray(fast.accepted)
    assert acc_ref.any() and (sign_guard is False or not acc_ref.all())  # both outcomes occur
    np.testing.assert_array_equal(acc_fast, acc_ref)  # identical accept/reject at every step
    # Accepted (and hence carried) gains: Newton converged to step < 1e-6 (error ~ step^2) vs
    # SDA-30 at round-off; docs/controller.md §11 asks for 1e-6 relative (observed 2e-9).
    K_ref, K_fast = np.asarray(ref.K), np.asarray(fast.K)
    rel = np.linalg.norm(K_fast - K_ref, axis=(2, 3)) / np.maximum(
        np.linalg.norm(K_ref, axis=(2, 3)), 1e-300
    )
    assert np.all(rel[np.linalg.norm(K_ref, axis=(2, 3)) > 0] < 1e-6), rel.max()


def test_hewer_cold_start_and_unstabilizable():
    rng = np.random.default_rng(21)
    systems = fam_generic(rng, 12) + _unstab_B_zero(rng, 6) + _unstab_eig_12(rng, 6)
    As, Bs = _stack(systems)
    Theta = np.concatenate([As, Bs], axis=2)
    K_prev = rng.standard_normal((len(systems), 1, 4))
    ref = _dmac_batch(Theta, K_prev)
    # Cold start: random (non-stabilizing) K_prev, no DC gain history: all go to SDA-30.
    cold = jax.jit(lambda t, k, g: hewer_gain(t, C, Q4, R1, k, g))
    fast, g_ref = cold(Theta, K_prev, jnp.full(24, jnp.nan))
    np.testing.assert_array_equal(np.asarray(fast.accepted), np.asarray(ref.accepted))
    assert np.all(np.asarray(fast.accepted[:12])) and not np.any(np.asarray(fast.accepted[12:]))
    np.testing.assert_array_equal(np.asarray(fast.K[12:]), K_prev[12:])  # rejected: K_prev kept
    # Accepted gains: either SDA itself or a certified Hewer limit, 1e-8 relative.
    np.testing.assert_allclose(np.asarray(fast.K), np.asarray(ref.K), rtol=1e-8, atol=0)
    np.testing.assert_array_equal(np.isnan(np.asarray(g_ref[12:])), True)  # nothing accepted
    # Warm start from the accepted gains (the common case inside the loop): accepted, same K.
    warm, _ = cold(Theta, fast.K, g_ref)  # same shapes: no recompilation
    np.testing.assert_array_equal(np.asarray(warm.accepted), np.asarray(ref.accepted))
    np.testing.assert_allclose(np.asarray(warm.K), np.asarray(fast.K), rtol=1e-8, atol=0)
