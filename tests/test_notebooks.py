"""The notebooks execute, at small size, in a fresh kernel of this interpreter.

Each notebook under ``notebooks/`` runs top to bottom with nbclient (``SFRJ_NOTEBOOK_SIZE=small``,
cwd a temporary directory, results under a temporary ``SFRJ_NOTEBOOK_OUT``); any cell error
fails that notebook's test. The kernel is pinned to the interpreter running pytest: a
``python3`` kernelspec is written to a temporary ``JUPYTER_PATH`` (which Jupyter searches before
the user's and the system's kernelspecs), and an injected first cell checks ``sys.prefix`` inside
the kernel.

The selected notebooks run concurrently, ``SFRJ_NOTEBOOK_JOBS`` kernels at a time (default 2:
each is mostly single-threaded XLA compilation, so two share a 2-core machine well), in one
module-scoped fixture; each notebook's test then reports its own result.

The stored notebooks must carry no outputs (they are executed here, and diffs stay readable).
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
#: per cell [s]: the slowest small-size cell (JAX compilation of a closed-loop batch) takes
#: 5-30 s depending on the machine's load
CELL_TIMEOUT = 300
PROBE = "import sys\nprint(sys.prefix)"


def _kernelspec(root: Path) -> Path:
    """A JUPYTER_PATH whose ``python3`` kernelspec runs this interpreter."""
    spec = root / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (sfrj test)",
        "language": "python",
    }))
    return root


async def _run_all(paths, workdir: Path, jobs: int) -> dict:
    gate = asyncio.Semaphore(jobs)

    async def one(path: Path):
        cwd = workdir / path.stem
        cwd.mkdir()
        nb = nbformat.read(path, as_version=4)
        nb.cells.insert(0, nbformat.v4.new_code_cell(PROBE))
        client = nbclient.NotebookClient(
            nb, timeout=CELL_TIMEOUT, kernel_name="python3", allow_errors=False,
            resources={"metadata": {"path": str(cwd)}},
        )
        async with gate:
            t0 = time.perf_counter()
            try:
                await client.async_execute()
                error = None
            except Exception as exc:  # noqa: BLE001 - reported by the notebook's own test
                error = exc
            return path, (nb, error, time.perf_counter() - t0)

    return dict(await asyncio.gather(*(one(p) for p in paths)))


@pytest.fixture(scope="module")
def executed(request, tmp_path_factory):
    """{path: (executed notebook, exception or None, seconds)} of the selected notebooks."""
    wanted = [item.callspec.params["path"] for item in request.session.items
              if getattr(item, "originalname", "") == "test_notebook_executes"]
    jobs = max(1, int(os.environ.get("SFRJ_NOTEBOOK_JOBS", "2")))
    root = tmp_path_factory.mktemp("notebooks")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JUPYTER_PATH", str(_kernelspec(root / "jupyter")))
        mp.setenv("SFRJ_NOTEBOOK_SIZE", "small")
        mp.setenv("SFRJ_NOTEBOOK_OUT", str(root / "results"))
        mp.setenv("MPLBACKEND", "Agg")
        from conftest import SUITE_CACHE

        if SUITE_CACHE:  # a suite run: the compilation cache the other files' subprocesses use
            mp.setenv("JAX_COMPILATION_CACHE_DIR", SUITE_CACHE)
        runs = root / "runs"
        runs.mkdir()
        return asyncio.run(_run_all(wanted, runs, jobs))


def test_notebooks_present():
    names = {p.name for p in NOTEBOOKS}
    assert {"01_operating_envelope.ipynb", "02_dmac_sweeps.ipynb",
            "03_monte_carlo_analysis.ipynb", "04_surrogate_accuracy.ipynb",
            "06_study_designs.ipynb"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_stored_stripped(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {i} has stored outputs"
            assert cell.execution_count is None, f"{path.name} cell {i} has an execution count"
    src = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "SFRJ_NOTEBOOK_SIZE" in src, f"{path.name} does not read SFRJ_NOTEBOOK_SIZE"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, executed):
    nb, error, elapsed = executed[path]
    if error is not None:
        pytest.fail(f"{path.name}: {type(error).__name__} after {elapsed:.0f} s:\n"
                    f"{str(error)[-3000:]}", pytrace=False)
    printed = "".join(o.get("text", "") for o in nb.cells[0].outputs).strip()
    assert Path(printed).resolve() == Path(sys.prefix).resolve(), (
        f"the kernel ran {printed!r}, not this interpreter's prefix {sys.prefix!r}")
    print(f"{path.name}: {elapsed:.1f} s")
