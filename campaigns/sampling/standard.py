"""The one map from probabilities and normal scores to a spec's laws (docs/studies.md §2,
docs/contracts.md §8): the QMC designs, the Gaussian copula and reliability's standard space all
call it, so they share one tail rule.

- **Quantile** (:func:`quantile`): a law's value at probability ``p`` with ``q = 1 - p`` computed
  by the caller; the upper half through ``isf(q)``, the lower through ``ppf(p)``, so the upper tail
  never goes through a rounded ``1 - p``. From a unit design (:func:`from_unit`) ``q = 1 - u`` is
  exact for ``u >= 1/2`` (Sterbenz); from a normal score (:func:`from_normal`) ``p = Phi(z)`` and
  ``q = Phi(-z)``, accurate to z ~ 37.
- **Copula** (:func:`correlate`): rows of independent normal scores ``z`` -> ``L z`` with ``L``
  the Cholesky factor (:func:`cholesky`) of the correlation matrix.
- **Standard space** (:class:`StandardSpace`, :func:`standard_space`): independent standard
  normals u -> the spec's random parameters, as ``sfrj reliability`` moves them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core import BadInput
from ..specs import EFFECT_PARAMS, PARAMS, frozen, random_params


def cholesky(matrix) -> np.ndarray:
    """The lower Cholesky factor of a correlation matrix (LinAlgError if not positive definite)."""
    return np.linalg.cholesky(np.asarray(matrix, dtype=float))


def correlate(z: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """Rows of independent normal scores ``z`` -> rows with correlation ``chol chol^T``."""
    return z @ chol.T


def quantile(law, p, q, upper) -> np.ndarray:
    """``law``'s values at probabilities ``p`` (``q = 1 - p``, computed accurately by the caller):
    ``isf(q)`` where ``upper``, else ``ppf(p)`` (module docstring)."""
    return np.where(upper, law.isf(q), law.ppf(p))


def from_unit(law, u) -> np.ndarray:
    """``law``'s values at the points ``u`` in (0, 1) of a unit design."""
    u = np.asarray(u, dtype=float)
    return quantile(law, u, 1.0 - u, u > 0.5)


def from_normal(law, z) -> np.ndarray:
    """``law``'s values at the normal scores ``z``: ``F^-1(Phi(z))``."""
    from scipy.special import ndtr

    z = np.asarray(z, dtype=float)
    # the upper tail through isf(Phi(-z)): no 1 - Phi(z) rounding at z ~ 5-8
    return quantile(law, ndtr(z), ndtr(-z), z > 0)


@dataclass
class StandardSpace:
    """The map u (independent standard normals) -> the spec's random parameters."""

    names: list[str]
    laws: list
    lo: np.ndarray
    hi: np.ndarray
    corr_idx: list[int] = field(default_factory=list)
    corr_L: np.ndarray | None = None

    @property
    def d(self) -> int:
        return len(self.names)

    def to_physical(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x [n, d], clipped [n])``: the physical values of the points ``u [n, d]``, and
        whether a value fell beyond its parameter's range (then it is the range's edge)."""
        v = np.array(u, dtype=float, copy=True)
        if self.corr_idx:
            v[:, self.corr_idx] = correlate(v[:, self.corr_idx], self.corr_L)
        x = np.empty_like(v)
        for j, law in enumerate(self.laws):
            x[:, j] = from_normal(law, v[:, j])
        clipped = np.any((x < self.lo) | (x > self.hi), axis=1)
        return np.clip(x, self.lo, self.hi), clipped


def standard_space(spec: dict) -> StandardSpace:
    """The standard space of a resolved spec (module docstring); BadInput where the spec draws
    something no design can fix (a grouped law, random commands, a sweep, a grid or a design of
    its own)."""
    for key in ("grid", "sweep", "design", "sampling"):
        if spec.get(key):
            raise BadInput(key, "<set>", "absent: sfrj reliability chooses every case's inputs "
                           "itself (a plain random spec)")
    if spec["commands"]["rule"] == "reachable-uniform":
        raise BadInput("commands.rule", "reachable-uniform",
                       '"fixed" or "reachable-fraction" (reachable-uniform draws each case\'s '
                       "commands from its case id, outside the standard space)")
    names = random_params(spec)
    if not names:
        raise BadInput("params", "<no random parameter>",
                       "at least one random law (normal, truncnorm, uniform, lognormal, beta, "
                       "triangular or choice)")
    laws, lo, hi = [], [], []
    for name in names:
        dist = spec["params"][name]
        if int(dist.get("group", 1)) != 1:
            raise BadInput(f"params.{name}.group", dist["group"],
                           "absent (a reliability point is one case)")
        laws.append(frozen(dist))
        _, a, b, lo_open, _ = PARAMS[name] if name in PARAMS else EFFECT_PARAMS[name][:5]
        a = -math.inf if a is None else float(a)
        lo.append(np.nextafter(a, math.inf) if lo_open else a)
        hi.append(math.inf if b is None else float(b))
    space = StandardSpace(names, laws, np.array(lo), np.array(hi))
    corr = spec.get("correlation")
    if corr:
        space.corr_idx = [names.index(p) for p in corr["params"]]
        space.corr_L = cholesky(corr["matrix"])
    return space

