"""The run face of the notebook API: ``campaigns.run(name_or_spec, out=DIR, **overrides)`` and
``campaigns.load(DIR)`` (docs/contracts.md §3).

>>> import campaigns
>>> c = campaigns.run("step", out="results/step", steps=200)          # doctest: +SKIP
>>> c.summary()["rate"], c.cases[["case_id", "status"]]                # doctest: +SKIP
>>> c.sql("SELECT status, count(*) FROM cases GROUP BY status")       # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from . import specs as specmod
from .core import BadInput
from .execution import run_spec
from .model.controllers import unloaded_module
from .results import Campaign, Store, StoreError, load


def _flatten(overrides: dict, prefix: str = "") -> dict:
    """``{"convergence": {"window": 10}}`` -> ``{"convergence.window": 10}``; a dict given for
    ``params.NAME`` replaces that law whole."""
    out = {}
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        whole = path.startswith("params.") and path.count(".") == 1
        if isinstance(value, dict) and not whole:
            out.update(_flatten(value, path + "."))
        else:
            out[path] = value
    return out


def resolve(name_or_spec, overrides: dict | None = None) -> dict:
    """The resolved spec of a built-in name, a TOML path or a (raw or resolved) spec dict, with
    overrides: keyword-style ``{"steps": 60, "convergence": {"window": 10}}`` or dotted keys
    ``{"params.alpha.std": 0.0}``."""
    flat = _flatten(overrides or {})
    if isinstance(name_or_spec, dict):
        return specmod.resolve(name_or_spec, flat)
    return specmod.load(name_or_spec, flat)


def run(name_or_spec, out=None, *, backend: str = "local", jobs: int | None = None,
        scheduler: str | None = None, progress: bool = True, **overrides) -> Campaign:
    """Run (or continue) a campaign and return its :class:`Campaign`.

    Parameters
    ----------
    name_or_spec : str, path or dict
        A built-in name (``step``, ``double-step``, ``sensitivity``, ``mc-alpha-eta``,
        ``mc-altitude-thrust``, ``mc-altitude-staircase``, ``full-burn``), a TOML spec file or
        a spec dict.
    out : path, optional
        Results directory [default ``results/<name>``]. An existing one holding the same spec
        is continued (its missing chunks run); another spec there is refused.
    backend, jobs, scheduler, progress
        See :func:`campaigns.execution.runner.run_spec`.
    **overrides
        Spec fields, e.g. ``cases=6, steps=60, controller="pi",
        convergence={"window": 10}, params={"altitude_m": 25e3}``; dotted keys through
        ``**{"params.alpha.std": 0.0}``.
    """
    spec = resolve(name_or_spec, overrides)
    out = Path(out) if out is not None else Path("results") / spec["name"]
    run_spec(spec, out, backend=backend, jobs=jobs, scheduler=scheduler, progress=progress)
    return load(out)


def results_dir(out) -> Path:
    """``out`` as a results directory to read: refused (StoreError, exit 2) where it is a file,
    naming the path and what is expected (the OS would say only "Not a directory")."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StoreError(out, "is a file, not a directory: expected a campaign results "
                         "directory (with manifest.json), as `sfrj campaign run --out DIR` "
                         "makes")
    return out


def resume(out, *, backend: str = "local", jobs: int | None = None,
           scheduler: str | None = None, progress: bool = True) -> Campaign:
    """Finish an interrupted campaign: run only its missing chunks.

    Refuses (StoreError) when the stored spec no longer resolves to the same spec (its hash) or
    the equilibrium table changed.
    """
    store = Store(results_dir(out))
    manifest = store.read_manifest()
    stored = manifest.get("spec")
    if not isinstance(stored, dict):
        raise StoreError(store.manifest_path, "holds no spec")
    ref = unloaded_module(stored.get("controller"))
    if ref is not None:  # a controller of the user's own: resume imports only what it is given
        raise StoreError(store.root, f"its controller needs {ref}, a module:NAME of your own "
                         "that resume never imports unasked", f"pass --controller {ref} to "
                         f"sfrj campaign resume (Python: campaigns.model.controllers.load("
                         f"{ref!r}) first)")
    try:
        spec = specmod.resolve(stored)
    except BadInput as exc:
        raise StoreError(store.manifest_path, f"its spec no longer validates ({exc})",
                         "start a new campaign") from None
    if specmod.spec_hash(spec) != manifest.get("spec_hash"):
        raise StoreError(store.root, "the spec changed since the campaign started "
                         "(its hash differs from the manifest's)", "start a new campaign")
    run_spec(spec, out, backend=backend, jobs=jobs, scheduler=scheduler, progress=progress,
             resume_only=True)
    return load(out)


__all__ = ["Campaign", "load", "resolve", "results_dir", "resume", "run"]
