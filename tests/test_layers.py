"""The campaign layer's layers hold (issue 33 item 4, docs/architecture.md §1), read from the AST
of every module of ``campaigns/`` (no import is executed):

1. **No import circle among modules.** Every ``import`` and ``from ... import`` of a
   ``campaigns`` module, at the top of a file or inside a function, is an edge; a package's
   ``__init__`` (its re-exports) is not a node, so ``from ..specs import resolve`` is an edge to
   the module that defines ``resolve``. The graph must have no strongly connected component of
   more than one module.
2. **No import of another module's underscore name**: ``from X import _y`` never appears for a
   ``campaigns`` module X, nor an attribute ``m._y`` of an imported ``campaigns`` module ``m``
   (a helper that siblings share is a public name). (Underscore names of ``sfrj`` are the
   physics package's business: ``campaigns`` reads ``sfrj.loop._simulate`` in the controller
   check and ``sfrj bench``, and says so in docs/architecture.md §1.)
3. **Each subpackage imports only the layers below it**, as :data:`LAYERS` (the table of
   docs/architecture.md §1) says.
4. **The package's own imports stand at the top of each file**, outside ``campaigns/cli/``
   (whose commands import their implementations when they run, so that ``sfrj --help`` starts
   without JAX: tests/test_cli_startup.py) and the package faces (``campaigns/__init__.py``:
   lazy re-exports).

The checker itself is tested on a small tree with a circle, a private import and a layer
violation (:func:`test_checker_finds_each_violation`), so a green run is not an empty one.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "campaigns"

#: layer -> the layers it may import (docs/architecture.md §1), bottom first. ``faces``: the
#: package's ``__init__`` and ``demo``; ``cli``: the ``sfrj`` command.
LAYERS: dict[str, tuple[str, ...]] = {
    "core": (),
    "model": ("core",),
    "specs": ("core", "model"),
    "sampling": ("core", "model", "specs"),
    "results": ("core", "model", "specs", "sampling"),
    "execution": ("core", "model", "specs", "sampling", "results"),
    "api": ("core", "model", "specs", "sampling", "results", "execution"),
    "studies": ("core", "model", "specs", "sampling", "results", "execution", "api"),
    "cli": ("core", "model", "specs", "sampling", "results", "execution", "api", "studies"),
    "faces": ("core", "model", "specs", "sampling", "results", "execution", "api", "studies", "cli"),
}
#: where lazy (in-function) imports of the package's own modules are allowed (item 4)
LAZY_OK = ("cli", "faces")


def _modules(pkg: Path) -> dict[str, Path]:
    out = {}
    for p in sorted(pkg.rglob("*.py")):
        rel = p.relative_to(pkg.parent).with_suffix("")
        if "builtin" in rel.parts:  # the built-in specs (data)
            continue
        out[".".join(rel.parts)] = p
    return out


def _layer(name: str, top: str) -> str:
    parts = name.split(".")
    if len(parts) == 1 or parts[1] in ("__init__", "demo"):
        return "faces"
    if parts[1] == "api":
        return "api"
    return parts[1]


def _defines(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef | ast.AsyncFunctionDef):
            out.add(node.name)
        elif isinstance(node, ast.Assign):
            out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.add(node.target.id)
    return out


def analyse(pkg: Path):
    """``(edges, private, lazy)`` of the package at ``pkg``: module -> set of modules it imports
    (re-exporting ``__init__`` resolved to the defining module), the imports of underscore names
    ``(module, line, what)``, and the in-function imports of the package's own modules."""
    top = pkg.name
    mods = _modules(pkg)
    inits = {n[: -len(".__init__")]: n for n in mods if n.endswith(".__init__")}
    defs = {n: _defines(p) for n, p in mods.items()}
    reexp: dict[str, dict[str, str]] = {}   # package -> name -> the module it came from

    def node_of(dotted: str) -> str | None:
        if dotted in mods:
            return dotted
        return inits.get(dotted)

    def resolve_name(package: str, name: str, seen=()) -> str | None:
        """The module a name imported from ``package`` comes from (through its __init__)."""
        init = inits.get(package)
        if init is None:
            return None
        if name in defs[init]:
            return init
        table = reexp.setdefault(package, {})
        if not table:
            for node in ast.parse(mods[init].read_text()).body:
                if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
                    for a in node.names:
                        table[a.asname or a.name] = f"{package}.{node.module}"
        src = table.get(name)
        if src is None:
            return None
        if src in inits and src not in seen:
            return resolve_name(src, name, (*seen, src)) or src
        return node_of(src)

    edges: dict[str, set[str]] = {n: set() for n in mods}
    private, lazy, broken = [], [], []
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        package = name.rsplit(".", 1)[0] if not name.endswith(".__init__") else name[:-9]
        if name.endswith(".__init__"):
            package = name[: -len(".__init__")]
        here = package.split(".")
        top_level = {id(n) for n in tree.body}
        aliases: dict[str, str] = {}
        for node in ast.walk(tree):
            targets: list[tuple[str, str | None]] = []   # (module or package, name or None)
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == top:
                        targets.append((a.name, None))
                        aliases[a.asname or a.name.split(".")[-1]] = a.name
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[: len(here) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                if mod.split(".")[0] != top:
                    if any(a.name.startswith("_") for a in node.names):
                        private.append((name, node.lineno, f"from {mod} import "
                                        + ", ".join(a.name for a in node.names)))
                    continue
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        private.append((name, node.lineno, f"from {mod} import {a.name}"))
                    if f"{mod}.{a.name}" in mods or f"{mod}.{a.name}" in inits:
                        targets.append((f"{mod}.{a.name}", None))
                        aliases[a.asname or a.name] = f"{mod}.{a.name}"
                    else:
                        targets.append((mod, a.name))
            else:
                if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                        and node.value.id in aliases and node.attr.startswith("_")
                        and not node.attr.startswith("__")):
                    private.append((name, node.lineno, f"{node.value.id}.{node.attr}"))
                continue
            for mod, nm in targets:
                if nm is not None and mod in inits:
                    dst = resolve_name(mod, nm) or inits[mod]
                else:
                    dst = node_of(mod)
                if dst is None:
                    broken.append((name, node.lineno, mod if nm is None else f"{mod}.{nm}"))
                    continue
                if dst == name:
                    continue
                if dst.endswith(".__init__") and nm is None and mod in inits:
                    # `from ..execution import engine` / `import campaigns.run`: the package itself
                    pass
                edges[name].add(dst)
                if id(node) not in top_level:
                    lazy.append((name, node.lineno, dst))
    analyse.broken = broken  # imports of campaigns modules that do not exist
    return edges, private, lazy


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan), ``__init__`` modules left
    out (package re-exports aside)."""
    graph = {n: {m for m in e if not m.endswith(".__init__")} for n, e in edges.items()
             if not n.endswith(".__init__")}
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer_violations(edges: dict[str, set[str]], top: str = "campaigns") -> list[str]:
    out = []
    for src, dsts in edges.items():
        a = _layer(src, top)
        for dst in dsts:
            b = _layer(dst, top)
            if a != b and b not in LAYERS[a]:
                out.append(f"{src} ({a}) imports {dst} ({b})")
    return sorted(out)


def test_every_own_import_resolves():
    """Every import of a ``campaigns`` module names one that exists (a stale relative import
    inside a function would otherwise pass every other check here)."""
    analyse(PKG)
    assert analyse.broken == []


def test_no_import_circle():
    edges, _, _ = analyse(PKG)
    assert len(edges) > 30 and sum(map(len, edges.values())) > 60  # the walk saw the package
    assert cycles(edges) == []


def test_no_private_name_crosses_a_module():
    _, private, _ = analyse(PKG)
    assert private == []


def test_each_layer_imports_only_the_layers_below():
    edges, _, _ = analyse(PKG)
    assert {_layer(n, "campaigns") for n in edges} == set(LAYERS)  # every layer has modules
    assert layer_violations(edges) == []


def test_own_imports_at_the_top():
    _, _, lazy = analyse(PKG)
    bad = [x for x in lazy if _layer(x[0], "campaigns") not in LAZY_OK]
    assert bad == []


def test_the_layer_table_is_the_documented_one():
    """docs/architecture.md §1 lists each layer with the layers it may import, as LAYERS."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| [^|]* \| ([^|]*) \|", text, re.M))
    assert set(rows) >= set(LAYERS) - {"faces"}
    for layer, below in LAYERS.items():
        if layer == "faces":
            continue
        documented = {x.strip("` ") for x in rows[layer].split(",") if x.strip("` —-")}
        assert documented == set(below), layer


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    pkg = tmp_path / "campaigns"
    for rel, text in files.items():
        p = pkg / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return pkg


def test_checker_finds_each_violation(tmp_path):
    """The slow twin of the four tests above: a tree built to break each rule once."""
    pkg = _tree(tmp_path, {
        "__init__.py": "",
        "core/__init__.py": "from .errors import BadInput\n",
        "core/errors.py": "class BadInput(ValueError):\n    pass\n",
        "specs/__init__.py": "from .spec import resolve\n",
        "specs/spec.py": "from ..core import BadInput\n\ndef resolve():\n"
                         "    from ..execution.runner import go\n    return go\n",
        "execution/__init__.py": "",
        "execution/runner.py": "from ..specs import resolve\nfrom ..core.errors import _hidden\n\n"
                         "def go():\n    return resolve\n",
        "core/memory.py": "from ..specs import resolve\n\ndef f():\n    from .gone import x\n",
    })
    edges, private, lazy = analyse(pkg)
    assert edges["campaigns.execution.runner"] >= {"campaigns.specs.spec", "campaigns.core.errors"}
    assert cycles(edges) == [["campaigns.execution.runner", "campaigns.specs.spec"]]
    assert [p[2] for p in private] == ["from campaigns.core.errors import _hidden"]
    assert [b[2] for b in analyse.broken] == ["campaigns.core.gone.x"]
    assert [(m, d) for m, _, d in lazy] == [("campaigns.specs.spec", "campaigns.execution.runner")]
    assert layer_violations(edges) == [
        "campaigns.core.memory (core) imports campaigns.specs.spec (specs)",
        "campaigns.specs.spec (specs) imports campaigns.execution.runner (execution)"]


@pytest.mark.parametrize("package", sorted(LAYERS.keys() - {"api", "faces", "cli"}))
def test_each_package_reexports_with_all(package):
    """Each subpackage's ``__init__`` names its public API in ``__all__``, and every name there
    exists (the re-exports are real)."""
    import importlib

    mod = importlib.import_module(f"campaigns.{package}")
    assert mod.__all__ and all(hasattr(mod, n) for n in mod.__all__)
