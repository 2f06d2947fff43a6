"""Import boundaries (docs/architecture.md): each checked in a fresh interpreter, where
``sys.modules`` shows exactly what an import pulled in."""

import ast
import json
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: what the pure-JAX core must never import (the edges' libraries and the other packages)
HEAVY = ("cantera", "pandas", "pyarrow", "joblib", "dask", "distributed", "duckdb",
         "matplotlib", "surrogate", "campaigns")


def _loaded_after(code: str) -> set[str]:
    probe = (f"import sys\n{code}\nimport json\n"
             "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       cwd=ROOT, check=True)
    return set(json.loads(p.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("code", [
    "import sfrj",
    "import sfrj.loop, sfrj.control, sfrj.physics.plant, sfrj.commands, sfrj.reference",
])
def test_core_imports_no_edge_library(code):
    loaded = _loaded_after(code)
    assert not loaded & set(HEAVY), f"{code!r} imported {sorted(loaded & set(HEAVY))}"
    assert "jax" in loaded  # the probe does see imports


def test_table_lookup_runs_without_cantera():
    code = ("import surrogate\nt = surrogate.default_table()\n"
            "float(t.lookup(1.0, 700.0, 3.0e4).T_eq)")
    loaded = _loaded_after(code)
    assert "cantera" not in loaded
    # and the Cantera names still work on demand
    assert "cantera" in _loaded_after("from surrogate import CanteraModel")


def test_campaigns_import_is_light():
    """``import campaigns`` (the notebook API) brings no data or plotting library up front."""
    loaded = _loaded_after("import campaigns")
    assert not loaded & {"cantera", "pandas", "pyarrow", "duckdb", "dask", "matplotlib",
                         "joblib"}


def test_sfrj_never_imports_surrogate_or_campaigns():
    """Static: no module of ``sfrj`` imports ``surrogate`` or ``campaigns``, even lazily inside a
    function (the runtime probes above only see module-level imports)."""
    bad = []
    for path in sorted((ROOT / "sfrj").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and
                     node.level == 0 else [])
            bad += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                    if n.split(".")[0] in ("surrogate", "campaigns", "cantera", "pandas",
                                           "pyarrow", "joblib", "dask", "duckdb")]
    assert not bad, bad
