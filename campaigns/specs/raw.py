"""Raw campaign specs (docs/contracts.md §4): the built-in TOML files, a spec file read with
:mod:`tomllib` (paths inside it anchored to its directory), and ``--set key=value`` overrides
(dotted keys, values parsed as TOML literals). What a raw spec means is
:mod:`campaigns.specs.model`.
"""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path

from ..core import BadInput, did_you_mean


def builtin_names() -> list[str]:
    """Names of the built-in campaigns (the TOML files shipped in ``campaigns/builtin``)."""
    files = resources.files("campaigns.builtin").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".toml"))


def _parse_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(where, "<file>", f"valid TOML ({exc})") from None


def load_raw(name_or_path: str | Path) -> dict:
    """Read a spec as a raw dict: a built-in name or a path to a ``.toml`` file."""
    s = str(name_or_path)
    if s in builtin_names():
        text = resources.files("campaigns.builtin").joinpath(f"{s}.toml").read_text()
        raw = _parse_toml(text, f"builtin {s}")
        raw.setdefault("name", s)
        return raw
    p = Path(s)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise _no_spec(s)
        raw = _parse_toml(p.read_text(), str(p))
        raw.setdefault("name", p.stem)
        _anchor_design(raw, p.parent)
        _anchor_table(raw, p.parent)
        _anchor_controller(raw, p.parent)
        return raw
    raise _no_spec(s)


def _no_spec(s: str) -> BadInput:
    """A spec that is neither a built-in name nor an existing file, with the closest of the
    built-in names and the ``.toml`` files beside the path given."""
    p = Path(s).expanduser()
    near = []
    try:
        if p.parent.is_dir():
            near = [str(Path(s).parent / f.name) if Path(s).parent != Path(".") else f.name
                    for f in p.parent.iterdir() if f.suffix == ".toml" and f.is_file()]
    except OSError:
        near = []
    return BadInput("spec", s, "a built-in name (" + ", ".join(builtin_names())
                    + ") or an existing .toml file" + did_you_mean(s, [*builtin_names(), *near]))


def _anchor_design(raw: dict, base: Path) -> None:
    """A relative ``design`` path of a spec file is relative to the file's directory."""
    d = raw.get("design")
    key = "path" if isinstance(d, dict) else None
    path = d.get("path") if key else d
    if isinstance(path, str) and path and not Path(path).expanduser().is_absolute():
        path = str((base / Path(path).expanduser()).resolve())
        if key:
            d[key] = path
        else:
            raw["design"] = path


def _anchor_table(raw: dict, base: Path) -> None:
    """A relative ``table`` path of a spec file is relative to the file's directory."""
    path = raw.get("table")
    if isinstance(path, str) and path and not Path(path).expanduser().is_absolute():
        raw["table"] = str((base / Path(path).expanduser()).resolve())


def _anchor_controller(raw: dict, base: Path) -> None:
    """A relative controller file (``controller = "FILE.toml"``) of a spec file is relative to
    the file's directory."""
    c = raw.get("controller")
    if isinstance(c, str) and c.endswith(".toml") and not Path(c).expanduser().is_absolute():
        raw["controller"] = str((base / Path(c).expanduser()).resolve())


def parse_set(item: str) -> tuple[str, object]:
    """Parse one ``--set key=value``: a dotted key and a TOML literal (bare words are strings)."""
    if "=" not in item:
        raise BadInput("--set", item, "key=value with a dotted key and a TOML value")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise BadInput("--set", item, "key=value with a dotted key and a TOML value")
    text = text.strip()
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text  # a bare word such as `controller=pi`
    return key, value


def apply_overrides(raw: dict, overrides: dict | None) -> dict:
    """Return a copy of ``raw`` with ``{"a.b": value}`` overrides applied (dotted paths)."""
    out = copy.deepcopy(raw)
    for key, value in (overrides or {}).items():
        parts = key.split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                # `params.alpha = 1e-7` then `--set params.alpha.std=...`: promote to a table
                if ".".join(parts[: i + 1]).startswith("params.") and i == 1:
                    nxt = node[part] = {"dist": "fixed", "value": nxt}
                else:
                    raise BadInput(".".join(parts[: i + 1]), nxt, "a table (for dotted --set)")
            node = nxt
        node[parts[-1]] = copy.deepcopy(value)  # never alias the caller's tables
    return out

