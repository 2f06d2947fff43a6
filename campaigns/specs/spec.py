"""Campaign specs resolved (docs/contracts.md §4): a raw spec (a built-in name, a TOML file or a
dict, :mod:`campaigns.specs.raw`) with its ``--set`` overrides in, one frozen
:class:`~campaigns.specs.model.ResolvedSpec` out, validated *before anything runs* by the models
of :mod:`campaigns.specs.model` (their fields, ranges, defaults and the rules between them; the
key table of docs/contracts.md §4.5 and ``docs/spec.schema.json`` are generated from the same
models). A bad value raises :class:`~campaigns.core.errors.BadInput` naming the field by its
dotted path and what it allows (the CLI turns that into exit 2).

A grid spec (``[grid]``, docs/studies.md §1) is resolved here: its base and every cell as
campaigns of their own (:func:`campaigns.specs.model.resolve_grid`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping

from .fields import canonical_json
from .model import ResolvedSpec, cell_raw, resolve_grid, validate
from .raw import apply_overrides, load_raw


def resolve(raw, overrides: dict | None = None, *, check_inert: bool = True) -> ResolvedSpec:
    """Validate a raw spec (plus dotted overrides) and return the resolved spec.

    ``raw`` may be a resolved spec (or its plain dict: a stored manifest's), which resolves to
    itself. ``check_inert``: refuse an input that would take no effect
    (:func:`campaigns.specs.model.inert_inputs`); a grid's cells are resolved without it, the
    grid refusing what no cell uses.

    Raises
    ------
    BadInput
        naming the offending field by its dotted path and the allowed values.
    """
    if isinstance(raw, ResolvedSpec):
        if not overrides:
            return raw  # frozen and valid: it resolves to itself
        raw = raw.as_dict()
    raw = apply_overrides(raw, overrides)
    if isinstance(raw, dict) and "grid" in raw:
        return resolve_grid(raw, resolve)
    return validate(raw, check_inert=check_inert)


def load(name_or_path, overrides: dict | None = None) -> ResolvedSpec:
    """Read (built-in name or TOML path), override and validate: the resolved spec."""
    if isinstance(name_or_path, dict | ResolvedSpec):
        return resolve(name_or_path, overrides)
    return resolve(load_raw(name_or_path), overrides)


def spec_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two (resolved) specs."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, Mapping) and isinstance(y, Mapping):
            out += spec_diff(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}")
    return out


def leaves(tree: Mapping, prefix: str = "") -> dict:
    """The leaves of a nested spec (a resolved spec, its ``as_dict()`` or a raw spec) by dotted
    key: every value that is not a table (a list is a leaf; an empty table is one too)."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, Mapping) and value:
            out.update(leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def value_sources(spec: Mapping, raw: Mapping, overrides=(), *, raw_source: str = "file"
                  ) -> dict[str, tuple[object, str]]:
    """Each leaf of the resolved ``spec`` (dotted key) with where its value came from:
    ``"--set"`` (a key of ``overrides``, or a table above or below it, gave it),
    ``raw_source`` (the raw spec: ``"file"``, ``"built-in"``) or ``"default"`` (the models'
    defaults, or derived from other values). A key the raw spec gave as a number where the
    resolved spec has a table (``params.alpha = 4e-7``) gives every leaf of that table; the
    ``[grid]``'s ``axes`` (resolved from its keys) come from where an axis was given.
    What ``sfrj campaign show`` prints."""
    given_raw = list(leaves(raw)) if isinstance(raw, Mapping) else []
    given_set = list(overrides)

    def gives(keys, key) -> bool:
        return any(k == key or key.startswith(k + ".") or k.startswith(key + ".")
                   or (key == "grid.axes" and k.startswith("grid.") and k != "grid.draws")
                   for k in keys)

    out = {}
    for key, value in leaves(spec.as_dict() if hasattr(spec, "as_dict") else spec).items():
        source = ("--set" if gives(given_set, key) else raw_source if gives(given_raw, key)
                  else "default")
        out[key] = (value, source)
    return out


# ----------------------------------------------------------------------------- grids


def overridden_by_grid(spec: dict, keys) -> str | None:
    """The first of the dotted ``keys`` (overrides given on top of a spec: ``--set``, the CLI's
    flags) that an axis of the resolved grid ``spec`` sets in every cell, so that the override
    would take no effect (None if there is none). The base spec may give an axis's key itself
    (it must be valid alone, e.g. a switch its magnitudes need)."""
    g = spec.get("grid")
    if not g:
        return None
    for key in keys:
        for axis in g["axes"]:
            if key == axis["key"] or key.startswith(axis["key"] + ".") or \
                    axis["key"].startswith(key + "."):
                return key
    return None


def cell_spec(spec, cell: int) -> ResolvedSpec:
    """The resolved spec of grid cell ``cell``: the campaign the cell equals, bitwise
    (docs/studies.md §1; its case ``i`` is the grid's draw ``i`` of that cell)."""
    return _cell_spec(canonical_json(spec), cell)


@functools.lru_cache(maxsize=4096)
def _cell_spec(spec_json: str, cell: int) -> ResolvedSpec:
    spec = json.loads(spec_json)
    g = spec["grid"]
    base = {k: v for k, v in spec.items() if k not in ("grid", "cases")}
    return resolve(cell_raw(base, g["axes"], cell, g["draws"]), check_inert=False)
