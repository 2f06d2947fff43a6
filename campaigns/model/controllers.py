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

import dataclasses
import importlib
import json
import math
import os
import sys
import tomllib
from pathlib import Path

from ..core import BadInput, did_you_mean
from .plant_inputs import equilibrium_model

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


def unloaded_module(name) -> str | None:
    """The ``module:NAME`` that controller ``name`` needs and this process has not loaded: the
    name itself, or the ``base`` of a controller file (read as text, nothing imported); None
    where there is none. What ``sfrj campaign resume`` names in its hint."""
    if is_file(name):
        try:
            name = tomllib.loads(Path(name).read_text()).get("base")
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
            return None
    if not isinstance(name, str) or ":" not in name or name.endswith(".toml"):
        return None
    return None if known(name) else name


def require(name: str, field: str = "controller") -> None:
    """Refuse (BadInput) a controller name that may not run here, saying what may."""
    if not isinstance(name, str) or not known(name):
        eps = sorted(_entry_points())
        raise BadInput(field, name, "a preset (" + ", ".join(sorted(
            n for n in _presets() if ":" not in n)) + ")"
            + (", an installed entry point (" + ", ".join(eps) + ")" if eps else "")
            + ", a module:NAME given with --controller on the command line (a spec never "
            "imports code), or an existing controller file FILE.toml (sfrj tune)"
            + did_you_mean(name, [*(n for n in _presets() if ":" not in n), *eps]))


def check(name: str) -> None:
    """Trace the loop with controller ``name`` on 4 cases x 3 steps (nothing compiled):
    refuse (BadInput, exit 2) one whose functions fail, with what failed."""
    import jax
    import numpy as np

    from sfrj import loop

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


# ----------------------------------------------------------------------------- controller files
# (docs/tuning.md §4: what `sfrj tune` writes and `--controller FILE.toml` reads)


#: per-case controller parameters ``sfrj tune`` may change, where the controller reads them
#: (``ControllerConfig.case_params``): name -> (lo, hi, scale); "log1m" is log(1 - x)
CASE_TUNABLE: dict[str, tuple[float, float, str]] = {
    "lam": (0.9, 0.99999, "log1m"),
    "R_theta": (1e-4, 1e6, "log"),
    "R_1": (1e-4, 1e4, "log"),
    "R_2": (1e-4, 1e4, "log"),
    "sigma_v": (1e-7, 1e-1, "log"),
}


FILE_FORMAT = 1


def controller_file_text(base: str, values: dict, params: list, provenance: dict) -> str:
    """A controller file (docs/tuning.md §4): the base controller, its tuned config fields
    (``[options]``), its tuned per-case parameters (``[params]``) and the provenance."""
    def lit(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v) if math.isfinite(v) else ('"nan"' if math.isnan(v) else '"inf"')
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(lit(x) for x in v) + "]"
        return json.dumps(str(v))

    lines = ["# sfrj controller file (docs/tuning.md §4): written by sfrj tune", "",
             f"format = {FILE_FORMAT}", f"base = {lit(base)}", ""]
    opts = {p.name: values[p.name] for p in params if p.where == "option"}
    case = {p.name: values[p.name] for p in params if p.where == "case"}
    if opts:
        lines += ["[options]"] + [f"{k} = {lit(float(v))}" for k, v in opts.items()] + [""]
    if case:
        lines += ["[params]"] + [f"{k} = {lit(float(v))}" for k, v in case.items()] + [""]
    lines += ["[provenance]"] + [f"{k} = {lit(v)}" for k, v in provenance.items()]
    return "\n".join(lines) + "\n"


def read_controller_file(path, field: str = "--controller") -> dict:
    """``{"base", "options", "params", "provenance"}`` of a controller file, validated: a base
    that may run here (a preset, an installed entry point, a module loaded on the command
    line: the file itself never names code to import), options that are tunable fields of its
    config, params the base reads, every value a finite number in its declared box."""
    from sfrj.control import PRESETS

    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise BadInput(field, str(path), f"a readable controller file ({exc.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(field, str(path), f"a controller file in TOML ({exc})") from None
    extra = set(raw) - {"format", "base", "options", "params", "provenance"}
    if extra:
        raise BadInput(f"{path}: {sorted(extra)[0]}", "", "format, base, [options], [params], "
                       "[provenance]")
    if raw.get("format") != FILE_FORMAT:
        raise BadInput(f"{path}: format", raw.get("format"), str(FILE_FORMAT))
    base = raw.get("base")
    if not isinstance(base, str) or base.endswith(".toml"):
        raise BadInput(f"{path}: base", base, "the name of a registered controller")
    if ":" in base and not known(base):  # a controller of the user's own: named by the user
        raise BadInput(f"{path}: base", base, f"a module:NAME loaded on this command line: "
                       f"give --controller {base} before --controller {path} "
                       "(docs/own-controller.md §2; a controller file never imports code)")
    require(base, field=f"{path}: base")
    cfg = PRESETS[base]
    declared = dict(type(cfg).tunable)
    out = {"base": base, "options": {}, "params": {}, "provenance": raw.get("provenance", {})}
    for section, table in (("options", declared),
                           ("params", {k: CASE_TUNABLE[k] for k in cfg.case_params
                                       if k in CASE_TUNABLE})):
        for k, v in (raw.get(section) or {}).items():
            where = f"{path}: {section}.{k}"
            if k not in table:
                raise BadInput(where, v, f"a tunable {section[:-1]} of {base}: "
                               + (", ".join(table) or "none"))
            lo, hi, _ = table[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and min(lo, hi) <= v <= max(lo, hi)):
                raise BadInput(where, v, f"a number in [{lo:g}, {hi:g}]")
            out[section][k] = float(v)
    return out


def load_controller_file(path, field: str = "--controller") -> tuple[str, dict]:
    """Register the controller of a controller file as a preset named by the file's path (as
    given); returns ``(name, params)``: ``params`` the per-case values the file sets, which the
    caller applies as ``params.NAME`` of the spec."""
    from sfrj.control import PRESETS

    data = read_controller_file(path, field)
    cfg = dataclasses.replace(PRESETS[data["base"]], **data["options"])
    name = str(path)
    PRESETS[name] = cfg
    return name, data["params"]

