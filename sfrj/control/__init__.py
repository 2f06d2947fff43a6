"""The control half of the core: identification, LQI design, the controllers and their presets.

=================  ================================================================  ========
module             what it holds                                                     works on
=================  ================================================================  ========
``rls``            matrix RLS with forgetting, its state a pytree (:class:`RLSState`)  one case
``lqi``            LQI augmentation, DARE by SDA, residual, DC gain, acceptance test,  one case
                   the safe DMAC gain :func:`dmac_gain` (all ``vmap``-able)
``_hewer``         :func:`hewer_gain`, the batched fast gain (warm Hewer + Lyapunov     a batch
                   certificate + compacted SDA fallback) in entry-list algebra
``base``           the controller interface (:class:`Controller`), normalization       --
``dmac``, ``pi``   the controllers                                                     --
``baselines``      the PI baselines without envelope normalization (``pi-raw``, ...)  --
``tuning``         their reproducible tuning from the plant (not imported here)        --
``dmac_incr``      the incremental (velocity-form) DMAC                                --
=================  ================================================================  ========

Public API (contracts §3): ``sfrj.control.lqi_gain(A, B, C, Q, R)`` and the names below.
Adding a controller: a module with ``Config`` and ``CONTROLLER``, an entry in :data:`REGISTRY`,
and optionally a preset in :data:`PRESETS` (docs/architecture.md).
"""

from typing import NamedTuple

from . import baselines, dmac, dmac_incr, pi
from ._hewer import HEWER_MAX_NZ, hewer_gain
from .base import Bounds, Controller, ControllerConfig, ControlOut, normalize
from .lqi import (
    CERT_TOL,
    K_MAX_CAP,
    RESIDUAL_TOL,
    X_NORM_CAP,
    GainResult,
    dare_residual,
    dc_gain,
    dmac_gain,
    lqi_augment,
    lqi_gain,
    lqr_gain_from_X,
    sda_dare,
)
from .rls import RLSState, rls_init, rls_update

#: controller kind -> its functions (the loop looks a config's controller up here)
REGISTRY: dict[str, Controller] = {dmac.Config.kind: dmac.CONTROLLER, pi.Config.kind: pi.CONTROLLER,
                                   dmac_incr.Config.kind: dmac_incr.CONTROLLER}
REGISTRY.update({baselines.RawConfig.kind: baselines.RAW,
                 baselines.RelativeConfig.kind: baselines.RELATIVE,
                 baselines.ScheduledConfig.kind: baselines.SCHEDULED,
                 baselines.TableConfig.kind: baselines.TABLE})

#: named controller configurations (``--controller NAME``)
PRESETS: dict[str, ControllerConfig] = {
    # the project's default: guard + known-sign starting integral gain + centred bounds +
    # anti-windup (evidence: docs/controller.md §10 and the rates in the campaigns' notes)
    "dmac": dmac.Config(sign_guard=True, centred_bounds=True, kq_init=-1.0, anti_windup=True),
    # exactly the paper (docs/controller.md §8): range bounds, [xi; u], K = 0 until the first accepted gain,
    # no guard, no anti-windup; u clipped to the cowl travel (docs/controller.md §8.6); sigma_v a variance
    # (the paper's N(0, sigma_v I)) and the SDA-30 reference gain (README: paper vs model)
    "dmac-paper": dmac.Config(noise_variance=True, gain="sda"),
    # the fixed-gain baseline, tuned once at 30 km (sfrj.control.pi)
    "pi": pi.Config(anti_windup=True),
    # the baselines without envelope normalization, tuned at 30 km to pi's nominal poles
    # (sfrj.control.baselines, sfrj.control.tuning; docs/controller.md §12)
    "pi-raw": baselines.RawConfig(anti_windup=True),
    "pi-normalized": baselines.RelativeConfig(anti_windup=True),
    "pi-scheduled": baselines.ScheduledConfig(anti_windup=True),
    # a 4 x 4 altitude x Mach table of kp, ki (32 numbers to tune), pi-scheduled's gains at
    # its knots until tuned (sfrj.control.baselines; docs/tuning.md §7)
    "pi-table": baselines.TableConfig(anti_windup=True),
    # incremental (velocity-form) DMAC: RLS on increments (no operating-point bias), the
    # known-sign guard, frozen scaling, the error state weighted 30 (docs/controller.md §13)
    "dmac-incr": dmac_incr.Config(error_weight=30.0),
    # the same with a constant in the increment model: the drift a trajectory causes at
    # constant input (docs/controller.md §13)
    "dmac-incr-affine": dmac_incr.Config(error_weight=30.0, affine=True),
    # the affine one with the last 4 input increments in the regressor: carries an actuator
    # delay of up to 3 steps (du_{k-3} reaches dxi_{k+1}; docs/controller.md §13.4)
    "dmac-incr-lag": dmac_incr.Config(error_weight=30.0, affine=True, input_lags=4),
}


class UserController(NamedTuple):
    """A controller from outside the package (docs/own-controller.md): its frozen config (a
    subclass of :class:`ControllerConfig` with its own ``kind``) and its functions."""

    config: ControllerConfig
    controller: Controller


def register(name: str, user: UserController) -> None:
    """Make ``user`` a preset called ``name`` (and its kind known to :func:`controller_of`):
    what ``--controller module:NAME`` and the ``sfrj.controllers`` entry points do. A kind
    already registered with other functions, or a name taken by another config, is refused
    (ValueError)."""
    if not isinstance(user, UserController):
        raise TypeError(f"{name}: a sfrj.control.UserController(config, controller), got "
                        f"{type(user).__name__}")
    cfg, ctrl = user
    if not isinstance(cfg, ControllerConfig) or not cfg.kind:
        raise TypeError(f"{name}: config must be a frozen ControllerConfig subclass with a kind")
    if not isinstance(ctrl, Controller):
        raise TypeError(f"{name}: controller must be a sfrj.control.Controller(init, observe, "
                        "design, act)")
    for field, box in type(cfg).tunable.items():
        value = getattr(cfg, field, None)
        ok = (isinstance(box, tuple) and len(box) == 3 and box[2] in ("linear", "log")
              and isinstance(value, float) and box[0] < box[1]
              and (box[2] != "log" or box[0] * box[1] > 0))
        if not ok:
            raise ValueError(f"{name}: tunable[{field!r}] must be (lo, hi, 'linear' | 'log') "
                             "for a float field of the config, lo < hi (of one sign for log)")
    if REGISTRY.get(cfg.kind, ctrl) != ctrl:
        raise ValueError(f"{name}: the kind {cfg.kind!r} is registered with other functions")
    if PRESETS.get(name, cfg) != cfg:
        raise ValueError(f"{name}: the name is taken by another controller")
    REGISTRY[cfg.kind] = ctrl
    PRESETS[name] = cfg


def controller_of(cfg: ControllerConfig) -> Controller:
    """The functions of the controller configured by ``cfg`` (a :data:`REGISTRY` lookup)."""
    try:
        return REGISTRY[cfg.kind]
    except KeyError:
        raise ValueError(f"no controller of kind {cfg.kind!r} is registered; known: "
                         + ", ".join(sorted(REGISTRY))) from None


__all__ = [
    "CERT_TOL", "K_MAX_CAP", "PRESETS", "REGISTRY", "RESIDUAL_TOL", "X_NORM_CAP", "Bounds",
    "ControlOut", "Controller", "ControllerConfig", "GainResult", "RLSState", "baselines",
    "controller_of",
    "dare_residual", "dc_gain", "dmac", "dmac_gain", "hewer_gain", "lqi_augment", "lqi_gain",
    "lqr_gain_from_X", "normalize", "pi", "rls_init", "rls_update", "sda_dare",
    "ControlOut", "Controller", "ControllerConfig", "GainResult", "RLSState", "controller_of",
    "dare_residual", "dc_gain", "dmac", "dmac_gain", "dmac_incr", "hewer_gain", "lqi_augment",
    "lqi_gain", "lqr_gain_from_X", "normalize", "pi", "rls_init", "rls_update", "sda_dare",
    "HEWER_MAX_NZ", "UserController", "register",
]
