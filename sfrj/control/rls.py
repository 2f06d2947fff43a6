"""Matrix recursive least squares with exponential forgetting (paper, Proposition).

Works on ONE system (one case) and is ``jax.vmap``-able over a batch. The state is a pytree,
:class:`RLSState` (``Theta``, ``P``), so a controller carries it as one leaf group.
Spec: ``docs/controller.md`` §2-§3 (step 2).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .lqi import _sym


class RLSState(NamedTuple):
    """RLS estimate and covariance of one system.

    Attributes
    ----------
    Theta : jax.Array, shape (n_xi, n_reg)
        Estimate [A B] (or [A B c], affine).
    P : jax.Array, shape (n_reg, n_reg)
        Covariance (``P`` is used for nothing else).
    """

    Theta: jax.Array
    P: jax.Array


def rls_init(n_xi: int = 3, n_reg: int = 4, R_theta: float = 1e2):
    """Initial RLS state Theta_0 = 0, P_0 = R_theta^-1 I (paper, Proposition; docs/controller.md §2).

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
    return RLSState(Theta, P)


def rls_update(Theta, P, regressor, xi, lam):
    """One matrix-RLS step with exponential forgetting (paper, Proposition; docs/controller.md §3 step 2).

    Minimizes J_k(Theta) = sum_{i=1}^k lam^(k-i) ||xi_i - Theta phi_{i-1}||^2
    + lam^k tr((Theta - Theta_0) R_theta (Theta - Theta_0)^T) recursively (the paper prints
    xi_k / phi_{k-1} inside the sum: a typo, docs/controller.md §3 notes):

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
    return RLSState(Theta_new, P_new)

