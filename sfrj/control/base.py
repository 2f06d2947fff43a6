"""The controller interface: the pure functions the closed loop calls, and nothing else.

A controller is a :class:`Controller` of four functions and a frozen config dataclass (a
subclass of :class:`ControllerConfig`, static under ``jit``). One control step is
``observe`` (per case) -> ``design`` (the whole batch, optional) -> ``act`` (per case):

============  ===========  ===================================================================
function      works on     what it does
============  ===========  ===================================================================
``init``      one case     ``(case, y0, envelope, cfg) -> (consts, state, bounds)``: per-case
                           constants (not carried), the initial state (a pytree, carried by
                           the loop's scan) and the normalization bounds it uses (reported)
``observe``   one case     ``(k, consts, state, y, command, envelope, cfg) -> (state, obs)``:
                           learn from the measurement ``y`` of step k (``envelope``: the
                           a-priori bounds at step k on a trajectory, else None); ``obs`` is
                           this step's private intermediate (normalized state and error)
``design``    the batch    ``(consts, state, obs, cfg) -> (state, obs)`` or None: a stage that
                           needs the whole batch at once (the DMAC gain: its SDA fallback is
                           compacted across cases)
``act``       one case     ``(consts, state, obs, v, cfg) -> (u, state, ControlOut)``: the
                           control law with excitation ``v``, ``u`` clipped to the cowl travel
============  ===========  ===================================================================

``y`` is what the controller measures, ``[p_t4 [Pa], X_CO [-], thrust [N]]``; it never sees the
plant's internal state. ``envelope`` is the designer's a-priori [lo, hi] of ``y`` (the nominal
model over the cowl travel and the burn, :func:`sfrj.loop.envelope_bounds`). The loop
(:mod:`sfrj.loop`) never names a controller: it looks the functions up once, at trace time, with
:func:`sfrj.control.controller_of`. Adding a controller is one module exposing a ``CONTROLLER``
and a ``Config``, one entry in :data:`sfrj.control.REGISTRY` and, optionally, a preset
(docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from ..physics.params import U_MAX, U_MIN

#: measured channels: y = [p_t4, X_CO, thrust] (xi is y normalized) [paper]
N_XI = 3


@dataclass(frozen=True)
class ControllerConfig:
    """Static options every controller has (subclasses add their own).

    Attributes
    ----------
    noise_variance : read the case's ``sigma_v`` as a variance (the paper's N(0, sigma_v I));
        default: a standard deviation (docs/controller.md §9)
    anti_windup : conditional integration while u saturates [ours]
    centred_bounds : centre the min-max normalization on the first measurement (k = 0, cowl at
        nominal), keeping the envelope's widths [ours, docs/controller.md §10]; else the envelope's range
    """

    kind: ClassVar[str] = ""
    #: numeric fields that may be per-case data (``CaseInputs.options``): the controller reads
    #: them only in its per-case functions (or broadcasts them in ``design``), so one compiled
    #: program serves every value
    batched: ClassVar[tuple[str, ...]] = ()
    #: the per-case controller parameters (``CaseInputs`` fields a campaign's ``[params]`` and
    #: ``[sweep]`` set) that this kind reads; every kind gets the excitation sigma_v on u. A
    #: campaign that sets another is refused (campaigns.specs.spec.inert_inputs)
    case_params: ClassVar[tuple[str, ...]] = ("sigma_v",)
    #: whether the kind normalizes by the a-priori envelope (the bounds of ``init``), so that
    #: the bounds' model (``effects.bounds_model``) reaches it
    uses_bounds: ClassVar[bool] = True
    #: numeric fields ``sfrj tune`` may change (docs/tuning.md §2): name -> (lo, hi, scale),
    #: scale "linear" or "log" (of the magnitude: lo and hi of one sign). In tuning they are
    #: per-case data like the ``batched`` fields (the loop accepts them in
    #: ``CaseInputs.options``), so one compiled program serves every value; a campaign keeps
    #: them static (its program and numbers are those of a config with these values)
    tunable: ClassVar[dict[str, tuple[float, float, str]]] = {}
    noise_variance: bool = False
    anti_windup: bool = False
    centred_bounds: bool = False

    def follows_bounds(self) -> bool:
        """Whether the normalization follows the envelope along a trajectory (``effects.bounds``
        = follow or frozen reaches it): :func:`following` at each step."""
        return self.uses_bounds


def following(envelope: Bounds, envelope0: Bounds, bounds0: Bounds) -> Bounds:
    """The bounds at a step whose a-priori envelope is ``envelope`` (a trajectory), for a
    controller that started on ``bounds0`` from ``envelope0``: the envelope, shifted by the
    start's centring offset scaled with the envelope's width (no shift without centring)."""
    width, width0 = envelope.hi - envelope.lo, envelope0.hi - envelope0.lo
    shift = (0.5 * (bounds0.lo + bounds0.hi) - 0.5 * (envelope0.lo + envelope0.hi)) * (
        width / width0)
    out = Bounds(envelope.lo + shift, envelope.hi + shift)
    follow = getattr(envelope, "follow", None)
    if follow is not None:  # an Envelope whose case keeps its start's bounds: exactly bounds0
        out = Bounds(jnp.where(follow, out.lo, bounds0.lo), jnp.where(follow, out.hi, bounds0.hi))
    return out


class Envelope(NamedTuple):
    """The a-priori bounds at a step of a trajectory that the loop hands ``observe``, with
    whether the case follows them (``follow``, per case: its ``bounds = "follow"`` as data; a
    case that does not keeps its start's bounds, exactly as with no envelope: see
    :func:`following`). A controller reads it as :class:`Bounds` (``lo``, ``hi``)."""

    lo: jax.Array  # [3]
    hi: jax.Array
    follow: jax.Array | None = None  # bool


def initial_bounds(y0, envelope: Bounds, cfg: ControllerConfig) -> Bounds:
    """The normalization a controller uses: the a-priori ``envelope``, or (``centred_bounds``)
    its widths centred on the first measurement ``y0``."""
    if not cfg.centred_bounds:
        return envelope
    half = 0.5 * (envelope.hi - envelope.lo)
    return Bounds(y0 - half, y0 + half)


class Bounds(NamedTuple):
    """Min-max normalization bounds of ``y = [p_t4 [Pa], X_CO, thrust [N]]``."""

    lo: jax.Array  # [3]
    hi: jax.Array


def normalize(y, b: Bounds):
    """Symmetric min-max to [-1, 1] [paper]."""
    return 2.0 * (y - b.lo) / (b.hi - b.lo) - 1.0


def normalized_error(y, command, b: Bounds):
    """``(xi, e)``: the normalized measurement and the normalized tracking error
    ``z = r_n - y_n`` of the thrust, both on the bounds ``b`` [-]."""
    xi = normalize(y, b)
    t_lo, t_hi = b.lo[2], b.hi[2]
    r_n = 2.0 * (command - t_lo) / (t_hi - t_lo) - 1.0
    return xi, r_n - xi[2]


class ControlOut(NamedTuple):
    """Per-step outputs every controller reports (history columns, contracts §5). A controller
    without an identified model reports ``Theta`` = 0, ``dc_gain`` = NaN, ``gain_accepted`` =
    False, and its fixed gains in ``K`` (paper layout [K_xi, K_q])."""

    z: jax.Array  # normalized tracking error r_n - y_n
    gain_accepted: jax.Array
    dc_gain: jax.Array
    K: jax.Array  # [N_XI + 1]
    Theta: jax.Array  # [N_XI, n_reg]


class Controller(NamedTuple):
    """A controller's functions (see the module docstring for their signatures)."""

    init: Callable
    observe: Callable
    design: Callable | None
    act: Callable


def saturate(u_raw, q, e, kq, anti_windup: bool):
    """``(u, q_next)``: u_raw clipped to the cowl travel [U_MIN, U_MAX], and the integrator
    q_{k+1} = q_k + e_k, frozen (conditional integration, ``anti_windup``) while u saturates and
    the error would push further into the limit (u moves by ``kq * e`` when q grows by e)."""
    u = jnp.clip(u_raw, U_MIN, U_MAX)
    if anti_windup:
        windup = (u != u_raw) & ((u_raw - u) * kq * e > 0)
        return u, jnp.where(windup, q, q + e)
    return u, q + e
