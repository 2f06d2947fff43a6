"""Tabulated HP equilibrium: the grid, the JAX lookup and the self-describing table file.

Grid design
-----------
The table is uniform in a transformed coordinate on every axis, so the cell of a query is found
by arithmetic (``floor``), never by ``searchsorted``:

- ``phi_G``: uniform in ``s = asinh((phi_G - phi_center) / phi_width)``, a smooth stretching
  that puts nodes closer together near ``phi_center`` (the stoichiometric bend) and further
  apart on the rich side; ``phi_width = inf`` gives uniform spacing in ``phi_G``;
- ``T_2``: uniform in ``T_2``;
- ``p_4``: uniform in ``log p_4`` (equilibrium depends on pressure through ``log p``).

Stored outputs are ``T_eq [K], gamma [-], R [J/(kg K)]`` and ``log X_CO`` (X_CO spans seven
orders of magnitude over the domain; its logarithm is smooth, and ``exp`` keeps it positive).

Interpolation
-------------
Tensor product, one order per axis: linear (2 nodes) or Catmull-Rom cubic (4 nodes, C1, on the
uniform transformed grid). An axis interpolated by Catmull-Rom carries one ghost node beyond
each end of the domain, tabulated like the others, so the stencil never leaves the table. The
shipped table uses ``method="cubic-phi"``: cubic in ``phi_G`` (the axis where the outputs bend),
linear in ``T_2`` and ``log p_4`` (where they are nearly linear); ``benchmarks/bench_lookup.py``
measures it against plain multilinear.

Queries outside the domain are clamped onto it and flagged (``clamped=True``); they never give
NaN. A NaN query gives NaN outputs (so a non-finite plant state stays visible).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from sfrj.physics.equilibrium import EquilibriumState

#: Version of the file layout; a file with another version is refused.
SCHEMA_VERSION = 1
#: Stored output channels, in this order along the last axis of ``values``.
CHANNELS = ("T_eq", "gamma", "R", "log_X_CO")
#: Interpolation orders (nodes per axis: 2 linear, 4 Catmull-Rom) for (phi_G, T_2, log p_4).
METHODS = {
    "linear": (2, 2, 2),
    "cubic-phi": (4, 2, 2),
    "cubic-phi-T": (4, 4, 2),
    "cubic-phi-p": (4, 2, 4),
    "cubic": (4, 4, 4),
}
DEFAULT_TABLE = "default_table.npz"


class TableError(ValueError):
    """A table file that cannot be used: unreadable, corrupted, wrong schema or inconsistent."""


class GridError(ValueError):
    """An invalid :class:`GridSpec`: ``field`` (a GridSpec field, or 'grid'), its ``value`` and
    what is ``allowed``."""

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"{field}={value!r}: allowed {allowed}")


@dataclass(frozen=True)
class GridSpec:
    """The table grid [SI units]. ``n_*`` count the nodes inside the domain, ends included.

    Attributes
    ----------
    phi_min, phi_max : domain of the gas-phase equivalence ratio phi_G [-]
    n_phi : nodes in phi_G
    phi_center, phi_width : stretching ``s = asinh((phi_G - phi_center)/phi_width)`` [-];
        ``phi_width = inf`` is uniform in phi_G
    T2_min, T2_max, n_T2 : combustor-entrance temperature T_2 [K], uniform
    p4_min, p4_max, n_p4 : station-4 pressure p_4 [Pa], uniform in log p_4
    method : interpolation, a key of :data:`METHODS`
    """

    phi_min: float = 0.3
    phi_max: float = 2.0
    n_phi: int = 61
    phi_center: float = 1.0
    phi_width: float = 0.5
    T2_min: float = 500.0
    T2_max: float = 1000.0
    n_T2: int = 41
    p4_min: float = 3.0e3
    p4_max: float = 150.0e3
    n_p4: int = 33
    method: str = "cubic-phi"

    def __post_init__(self):
        # the one validation of a grid: the CLI maps GridError's field to its flag
        if self.method not in METHODS:
            raise GridError("method", self.method, "one of " + ", ".join(METHODS))
        for lo, hi, n, name in self._ranges():
            for key, x in ((f"{name}_min", lo), (f"{name}_max", hi)):
                if not math.isfinite(x):
                    raise GridError(key, x, "a finite number")
            if not lo > 0:
                raise GridError(f"{name}_min", lo, "> 0")
            if not lo < hi:
                raise GridError(f"{name}_min", [lo, hi], f"{name}_min < {name}_max")
            if int(n) != n or n < 2:
                raise GridError(f"n_{name}", n, "an integer >= 2")
        if not self.phi_width > 0:
            raise GridError("phi_width", self.phi_width, "> 0 (inf for uniform)")
        phi, T, _ = self.nodes()
        if phi[0] <= 0.0 or T[0] <= 0.0:  # a cubic axis's ghost node must still be physical
            raise GridError(
                "grid", f"ghost node phi_G={phi[0]:.3g}, T_2={T[0]:.3g} K",
                "a physical ghost node below the domain: more nodes, a narrower range or "
                "method='linear'")

    def _ranges(self):
        return ((self.phi_min, self.phi_max, self.n_phi, "phi"),
                (self.T2_min, self.T2_max, self.n_T2, "T2"),
                (self.p4_min, self.p4_max, self.n_p4, "p4"))

    @property
    def orders(self) -> tuple[int, int, int]:
        """Interpolation order per axis (phi_G, T_2, log p_4): 1 linear, 3 cubic."""
        return METHODS[self.method]

    @property
    def ghosts(self) -> tuple[int, int, int]:
        """Ghost nodes beyond each end, per axis (1 for a cubic axis)."""
        return tuple(o // 2 - 1 for o in self.orders)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Stored nodes per axis, ghosts included."""
        n = (self.n_phi, self.n_T2, self.n_p4)
        return tuple(int(k) + 2 * g for k, g in zip(n, self.ghosts, strict=True))

    # --- transformed coordinates (work on NumPy and JAX arrays alike) -------------------------
    def s_phi(self, phi_G, xp=np):
        """The phi_G axis coordinate: asinh((phi_G - center) / width), or phi_G if uniform."""
        if math.isinf(self.phi_width):
            return phi_G
        return xp.arcsinh((phi_G - self.phi_center) / self.phi_width)

    def phi_of_s(self, s):
        """Inverse of :meth:`s_phi`."""
        if math.isinf(self.phi_width):
            return s
        return self.phi_center + self.phi_width * np.sinh(s)

    def transformed_bounds(self):
        """(lo, hi) of each axis in its uniform coordinate (s, T_2, log p_4)."""
        return ((float(self.s_phi(self.phi_min)), float(self.s_phi(self.phi_max))),
                (self.T2_min, self.T2_max),
                (math.log(self.p4_min), math.log(self.p4_max)))

    def nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node coordinates in physical units (phi_G [-], T_2 [K], p_4 [Pa]), ghosts included."""
        out = []
        n = (self.n_phi, self.n_T2, self.n_p4)
        for (lo, hi), k, g in zip(self.transformed_bounds(), n, self.ghosts, strict=True):
            h = (hi - lo) / (k - 1)
            out.append(lo + h * np.arange(-g, k + g))
        return self.phi_of_s(out[0]), out[1], np.exp(out[2])

    def to_dict(self) -> dict:
        """JSON-ready fields (an infinite ``phi_width`` as the string "inf")."""
        d = dataclasses.asdict(self)
        d["phi_width"] = "inf" if math.isinf(self.phi_width) else self.phi_width
        return d

    @classmethod
    def from_dict(cls, d: dict) -> GridSpec:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["phi_width"] = float(d["phi_width"])
        return cls(**d)


def _weights(t, order):
    """Interpolation weights of the ``order`` stencil nodes for local coordinate t in [0, 1]."""
    if order == 2:
        return jnp.stack([1.0 - t, t], axis=-1)
    t2 = t * t
    t3 = t2 * t
    # Catmull-Rom (cubic Hermite with centred-difference slopes): C1, exact for quadratics.
    return 0.5 * jnp.stack(
        [-t3 + 2.0 * t2 - t, 3.0 * t3 - 5.0 * t2 + 2.0, -3.0 * t3 + 4.0 * t2 + t, t3 - t2],
        axis=-1,
    )


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Table:
    """Tabulated HP equilibrium behind the equilibrium protocol (pure JAX, float64).

    A JAX pytree: ``values`` (stored nodes x 4 channels, flattened to rows) and ``cells`` (the
    same numbers in the lookup's layout, derived from ``values`` when the table is made) are the
    leaves; the grid, ``f_stoich`` and the provenance (a JSON string) are static.

    Attributes
    ----------
    values : (N, 4) array, rows in C order of the grid ``spec.shape``, channels :data:`CHANNELS`
    spec : the grid
    f_stoich : stoichiometric fuel/air mass ratio of the tabulated air and fuel [-]
    provenance_json : build provenance and error certificate, as JSON
    cells : 1-D array, the lookup layout (:func:`cell_layout`); computed from ``values`` if None
    """

    values: jax.Array
    spec: GridSpec = field(metadata=dict(static=True))
    f_stoich: float = field(metadata=dict(static=True))
    provenance_json: str = field(default="{}", metadata=dict(static=True))
    cells: jax.Array | None = None

    def __post_init__(self):
        if self.cells is None and isinstance(self.values, (np.ndarray, jax.Array)) \
                and not isinstance(self.values, jax.core.Tracer):
            object.__setattr__(self, "cells", jnp.asarray(cell_layout(
                np.asarray(self.values).reshape(self.spec.shape + (len(CHANNELS),)),
                self.spec.orders)))

    @property
    def provenance(self) -> dict:
        """Species, Cantera version, build time, failed or filled nodes, certificate."""
        return json.loads(self.provenance_json)

    @property
    def certificate(self) -> dict | None:
        """The stored error certificate (None if the table was built without one)."""
        return self.provenance.get("certificate")

    def grid_values(self) -> np.ndarray:
        """The stored values as a NumPy array of shape ``spec.shape + (4,)``."""
        return np.asarray(self.values).reshape(self.spec.shape + (len(CHANNELS),))

    def lookup(self, phi_G, T_2, p_4) -> EquilibriumState:
        """HP equilibrium at (phi_G [-], T_2 [K], p_4 [Pa]), interpolated; broadcasts.

        Returns an :class:`~sfrj.physics.equilibrium.EquilibriumState` (T_eq [K], gamma [-],
        R [J/(kg K)], X_CO [-], clamped). Queries outside the grid are clamped onto it and
        flagged with ``clamped=True``. jit-, vmap- and grad-able.
        """
        return _lookup(self, phi_G, T_2, p_4)

    def save(self, path) -> Path:
        """Write the table to ``path`` atomically (:func:`save_table`)."""
        return save_table(self, path)


def cell_layout(grid: np.ndarray, orders) -> np.ndarray:
    """The lookup layout of the stored grid (n_phi', n_T', n_p', 4): one record per
    (T_2 cell j, p_4 cell k, phi_G node i) holding the ``o_T x o_p`` corner nodes x 4 channels,
    ordered (j, k, i), flattened.

    A query's whole stencil, ``o_phi`` consecutive phi_G nodes of one (j, k) record row, is
    then ONE contiguous slice of ``o_phi * o_T * o_p * 4`` numbers (64 for ``cubic-phi``): one
    gather per lookup instead of one per stencil corner. Costs ``o_T * o_p`` times the storage
    (10 MB for the shipped table), built in memory when the table is made, never stored.
    """
    _, o_T, o_p = orders
    n_i, n_j, n_k, n_c = grid.shape
    nj, nk = n_j - o_T + 1, n_k - o_p + 1
    out = np.empty((nj, nk, n_i, o_T, o_p, n_c))
    for a in range(o_T):
        for b in range(o_p):
            # out[j, k, i, a, b] = grid[i, j + a, k + b]
            out[:, :, :, a, b] = np.transpose(grid[:, a:a + nj, b:b + nk], (1, 2, 0, 3))
    return np.ascontiguousarray(out).reshape(-1)


@jax.jit
def _lookup(table: Table, phi_G, T_2, p_4) -> EquilibriumState:
    spec = table.spec
    phi_G, T_2, p_4 = jnp.broadcast_arrays(
        jnp.asarray(phi_G, jnp.float64), jnp.asarray(T_2, jnp.float64),
        jnp.asarray(p_4, jnp.float64),
    )
    shape_q = phi_G.shape
    phi_G, T_2, p_4 = (x.reshape(-1) for x in (phi_G, T_2, p_4))
    clamped = ((phi_G < spec.phi_min) | (phi_G > spec.phi_max) | (T_2 < spec.T2_min)
               | (T_2 > spec.T2_max) | (p_4 < spec.p4_min) | (p_4 > spec.p4_max))
    coords = (
        spec.s_phi(jnp.clip(phi_G, spec.phi_min, spec.phi_max), xp=jnp),
        jnp.clip(T_2, spec.T2_min, spec.T2_max),
        jnp.log(jnp.clip(p_4, spec.p4_min, spec.p4_max)),
    )
    o_phi, o_T, o_p = spec.orders
    n_dom = (spec.n_phi, spec.n_T2, spec.n_p4)
    idx, ts = [], []
    for x, (lo, hi), n in zip(coords, spec.transformed_bounds(), n_dom, strict=True):
        h = (hi - lo) / (n - 1)
        u = (x - lo) * (1.0 / h)  # index coordinate inside the domain, [0, n-1]
        # cell; the last cell takes u = n-1 with t = 1. A NaN query gets cell 0 (the gather
        # index must stay in bounds) and NaN weights, so its outputs are NaN. A cubic stencil
        # starts one node before the cell, i.e. at stored index i (one ghost node) for both
        # orders.
        i = jnp.clip(jnp.nan_to_num(jnp.floor(u)), 0, n - 2)
        idx.append(i.astype(jnp.int32))
        ts.append(u - i)
    # record (j, k, i) of :func:`cell_layout`; its stencil is one contiguous slice
    n_i = spec.shape[0]
    width = o_T * o_p * len(CHANNELS)
    start = ((idx[1] * (spec.n_p4 - 1) + idx[2]) * n_i + idx[0]) * width
    rows = jax.lax.gather(
        table.cells, start[:, None],
        jax.lax.GatherDimensionNumbers(offset_dims=(1,), collapsed_slice_dims=(),
                                       start_index_map=(0,)),
        slice_sizes=(o_phi * width,), mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS,
    ).reshape(-1, o_phi, o_T * o_p, len(CHANNELS))
    w_phi, w_T, w_p = (_weights(t, order) for t, order in zip(ts, spec.orders, strict=True))
    out = 0.0
    for a in range(o_phi):
        for b in range(o_T):
            for c in range(o_p):
                w = w_phi[:, a] * w_T[:, b] * w_p[:, c]
                out = out + w[:, None] * rows[:, a, b * o_p + c]
    # materialize once: without the barrier XLA re-fuses (recomputes) the stencil sum into
    # every consumer of T_eq, gamma and R
    out = jax.lax.optimization_barrier(out)
    out = out.reshape(shape_q + (len(CHANNELS),))
    return EquilibriumState(out[..., 0], out[..., 1], out[..., 2], jnp.exp(out[..., 3]),
                            clamped.reshape(shape_q))


# --- the file ---------------------------------------------------------------------------------
_ARRAYS = ("values", "retried_coords", "retried_solver", "filled_coords")


def _digest(arrays: dict[str, np.ndarray], meta_json: str) -> str:
    """SHA-256 over every data array (name, dtype, shape, bytes) and the metadata JSON."""
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(meta_json.encode())
    return h.hexdigest()


def _records(table: Table) -> dict[str, np.ndarray]:
    prov = table.provenance
    rec = prov.get("failures", {})
    retried = rec.get("retried", [])
    filled = rec.get("filled", [])
    return {
        "retried_coords": np.array([r[:3] for r in retried], float).reshape(-1, 3),
        "retried_solver": np.array([str(r[3]) for r in retried], dtype="U16").reshape(-1),
        "filled_coords": np.array(filled, float).reshape(-1, 3),
    }


def save_table(table: Table, path) -> Path:
    """Write ``table`` to one self-describing ``.npz`` file (written atomically)."""
    path = Path(path)
    meta = {
        "schema_version": SCHEMA_VERSION,
        "grid": table.spec.to_dict(),
        "channels": list(CHANNELS),
        "f_stoich": table.f_stoich,
        "provenance": table.provenance,
    }
    meta_json = json.dumps(meta, sort_keys=True)
    arrays = {"values": np.asarray(table.values, np.float64).reshape(table.spec.shape + (4,))}
    arrays.update(_records(table))
    digest = _digest(arrays, meta_json)
    buf = io.BytesIO()
    np.savez_compressed(buf, meta=np.array(meta_json), sha256=np.array(digest), **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    # a unique temporary beside the target, removed on any failure (a full disk leaves neither
    # a partial table nor a stray temporary; the old table, if any, stays intact)
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_table(path) -> Table:
    """Read and verify a table file; raises :class:`TableError` naming the problem."""
    path = Path(path)
    if not path.is_file():
        raise TableError(f"table file not found: {path}")
    try:
        # open the file ourselves: np.load(path) leaks its handle when the file starts like a
        # zip but is not one (numpy 2.4), a ResourceWarning at garbage collection
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # zip/CRC/format errors from a damaged file
        raise TableError(f"table file {path} is unreadable or corrupted: {exc}") from None
    missing = [k for k in ("meta", "sha256", *_ARRAYS) if k not in data]
    if missing:
        raise TableError(f"table file {path} lacks {missing}: not an sfrj table")
    meta_json = str(data["meta"])
    try:
        meta = json.loads(meta_json)
    except json.JSONDecodeError as exc:
        raise TableError(f"table file {path}: metadata is not valid JSON ({exc})") from None
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise TableError(
            f"table file {path} has schema version {version!r}, this code reads version "
            f"{SCHEMA_VERSION}; rebuild it with `sfrj table build`"
        )
    digest = _digest(data, meta_json)
    if digest != str(data["sha256"]):
        raise TableError(
            f"table file {path} fails its SHA-256 checksum (stored {str(data['sha256'])[:12]}..., "
            f"computed {digest[:12]}...): the data were modified or corrupted"
        )
    try:
        spec = GridSpec.from_dict(meta["grid"])
    except (TypeError, ValueError, KeyError) as exc:
        raise TableError(f"table file {path}: bad grid spec ({exc})") from None
    values = data["values"]
    if values.shape != spec.shape + (len(CHANNELS),) or values.dtype != np.float64:
        raise TableError(
            f"table file {path}: values have shape {values.shape} {values.dtype}, the grid "
            f"needs {spec.shape + (len(CHANNELS),)} float64"
        )
    if not np.all(np.isfinite(values)):
        raise TableError(f"table file {path}: values contain non-finite entries")
    return Table(
        values=jnp.asarray(values.reshape(-1, len(CHANNELS))),
        spec=spec,
        f_stoich=float(meta["f_stoich"]),
        provenance_json=json.dumps(meta["provenance"], sort_keys=True),
    )


def default_table_path() -> Path:
    """Where the shipped table lives (package data)."""
    return Path(str(resources.files("surrogate") / "data" / DEFAULT_TABLE))


@functools.lru_cache(maxsize=1)
def default_table() -> Table:
    """The shipped default table (loaded once, verified, cached)."""
    return load_table(default_table_path())
