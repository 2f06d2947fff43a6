"""Controllers from outside the package (docs/own-controller.md): ``--controller module:NAME``
and the ``sfrj.controllers`` entry-point group.

Which code runs is the user's choice, never a spec's: a spec (a file someone sent, a manifest
being resumed) may name a preset, an installed entry point, or a ``module:NAME`` that *this*
process was given on its command line (or registered through the Python API). Naming any other
``module:NAME`` is refused (exit 2) without importing it.

- :func:`load` imports ``module`` (the current directory first on the path, as ``python -m``
  does), takes ``NAME`` (a :class:`sfrj.control.UserController`), checks it once
  (:func:`check`) and registers it as a preset called ``module:NAME``; it also adds the name to
  ``SFRJ_CONTROLLERS``, which the worker processes (joblib, a dask LocalCluster) inherit, so
  they may import it too.
- :func:`known` says whether a name may run here: a preset, a registered name, an entry point
  (loaded and checked on first use: an installed package is the user's choice), or a name in
  ``SFRJ_CONTROLLERS`` (a worker of a process that loaded it).
- :func:`check` runs the controller's functions through the loop's tracing on a 4-case,
  3-step batch (``jax.eval_shape`` of the whole loop: shapes, dtypes, the state's pytree kept
  from step to step, the outputs of :class:`sfrj.control.base.ControlOut`), compiling nothing,
  and refuses a bad controller with exit 2 saying what is wrong.
"""

from __future__ import annotations

import importlib
import os
import sys

from .errors import BadInput

#: entry-point group of installed controller packages
GROUP = "sfrj.controllers"
#: the names this process (or its parent) loaded from the command line: workers may import them
ENV = "SFRJ_CONTROLLERS"


def _presets():
    from sfrj.control import PRESETS

    return PRESETS


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=GROUP)}


def _import(ref: str):
    module, _, attr = ref.partition(":")
    if not module or not attr or not module.replace(".", "").replace("_", "").isalnum():
        raise BadInput("--controller", ref, "a preset, or module:NAME (a module on the path "
                       "and a sfrj.control.UserController in it)")
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise BadInput("--controller", ref, f"an importable module:NAME ({type(exc).__name__}: "
                       f"{exc})") from None
    return obj


def _register(name: str, obj) -> None:
    from sfrj import control

    try:
        control.register(name, obj)
    except (TypeError, ValueError) as exc:
        raise BadInput("--controller", name, f"a controller sfrj can register: {exc}") from None
    try:
        check(name)
    except BadInput:
        control.PRESETS.pop(name, None)
        raise


def load(ref: str) -> str:
    """Import, check and register the ``module:NAME`` the user named; returns the name."""
    if ref in _presets():
        return ref
    _register(ref, _import(ref))
    allowed = [r for r in os.environ.get(ENV, "").split(",") if r]
    if ref not in allowed:
        os.environ[ENV] = ",".join([*allowed, ref])
    return ref


def is_file(name) -> bool:
    """Whether ``name`` names a controller file (``*.toml``: numbers over a registered base,
    written by ``sfrj tune``; docs/tuning.md §4)."""
    return isinstance(name, str) and name.endswith(".toml")


def file_hash(name) -> str | None:
    """SHA-256 of the controller file ``name`` (None for any other controller): recorded in a
    campaign's manifest, so that resume refuses a changed file."""
    if not is_file(name):
        return None
    import hashlib
    from pathlib import Path

    return "file-sha256:" + hashlib.sha256(Path(name).read_bytes()).hexdigest()


def known(name: str) -> bool:
    """Whether controller ``name`` may run in this process (registering it on first use where it
    is an entry point, a name a parent process loaded, or a controller file: numbers only, read
    afresh at each call); never imports anything else."""
    if is_file(name):
        from pathlib import Path

        if not Path(name).is_file():
            return False
        from .tuning import load_controller_file

        load_controller_file(name, field="controller")
        return True
    if name in _presets():
        return True
    if name in [r for r in os.environ.get(ENV, "").split(",") if r]:
        _register(name, _import(name))
        return True
    eps = _entry_points() if ":" not in name else {}
    if name in eps:
        try:
            obj = eps[name].load()
        except Exception as exc:  # an installed package that fails to import
            raise BadInput("controller", name, f"an entry point of {GROUP} that loads "
                           f"({type(exc).__name__}: {exc})") from None
        _register(name, obj)
        return True
    return False


def require(name: str, field: str = "controller") -> None:
    """Refuse (BadInput) a controller name that may not run here, saying what may."""
    if not isinstance(name, str) or not known(name):
        eps = sorted(_entry_points())
        raise BadInput(field, name, "a preset (" + ", ".join(sorted(
            n for n in _presets() if ":" not in n)) + ")"
            + (", an installed entry point (" + ", ".join(eps) + ")" if eps else "")
            + ", a module:NAME given with --controller on the command line (a spec never "
            "imports code), or an existing controller file FILE.toml (sfrj tune)")


def check(name: str) -> None:
    """Trace the loop with controller ``name`` on 4 cases x 3 steps (nothing compiled):
    refuse (BadInput, exit 2) one whose functions fail, with what failed."""
    import jax
    import numpy as np

    from sfrj import loop

    from .plant_inputs import equilibrium_model

    cfg = loop.LoopConfig(n_steps=3).with_controller(name)
    ccfg = cfg.controller
    # the batched and tunable fields as data, as campaigns and sfrj tune run them
    lifted = dict.fromkeys((*ccfg.batched, *type(ccfg).tunable))
    cases = loop.make_cases(command=np.full((4, 3), 100.0), case_id=np.arange(4),
                            options={k: getattr(ccfg, k) for k in lifted} or None)
    try:
        hist, _ = jax.eval_shape(lambda c, e: loop._simulate(c, cfg, e), cases,
                                 equilibrium_model("table"))
        u = hist.u
        if u.shape != (4, 3) or u.dtype != np.float64:
            raise TypeError(f"act must return u as a float64 scalar per case (got "
                            f"{u.dtype}{list(u.shape[2:])})")
    except BadInput:
        raise
    except Exception as exc:
        what = " ".join(str(exc).split())[:300]
        raise BadInput("--controller", name, f"a controller the loop can run: "
                       f"{type(exc).__name__}: {what}") from None
