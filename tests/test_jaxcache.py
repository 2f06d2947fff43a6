"""The persistent compilation cache of the campaign layer (campaigns/jaxcache.py): a second
process finds the compiled loop on disk, and the numbers do not depend on where the executable
came from. Real processes, a real cache directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = """
import json, sys, time
t0 = time.perf_counter()
import campaigns, jax
c = campaigns.run("mc-alpha-eta", out=sys.argv[1], cases=8, chunk=8, steps=80, progress=False)
print(json.dumps({"dir": jax.config.jax_compilation_cache_dir,
                  "numbers": c.cases[["final_abs_error_N", "max_plant_residual",
                                      "bound_lo_thrust_N"]].to_numpy().tolist(),
                  "wall": time.perf_counter() - t0}))
"""


def _run(tmp_path, name, **env):
    e = dict(os.environ, **env)
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / name)], env=e,
                       capture_output=True, text=True, check=True, timeout=600)
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_second_process_loads_the_compiled_loop(tmp_path):
    cache = tmp_path / "cache"
    first = _run(tmp_path, "a", SFRJ_CACHE_DIR=str(cache))
    assert first["dir"] == str(cache)
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "the first process stored nothing"
    second = _run(tmp_path, "b", SFRJ_CACHE_DIR=str(cache))
    assert second["numbers"] == first["numbers"]  # bitwise: same executable either way
    off = _run(tmp_path, "c", SFRJ_CACHE_DIR=str(tmp_path / "unused"), SFRJ_JAX_CACHE="off")
    assert not off["dir"] and not (tmp_path / "unused").exists()
    assert off["numbers"] == first["numbers"]


NO_TRACE = """
import json, sys
import sfrj.loop
def traced(*a, **k):
    raise AssertionError("the loop was traced")
if sys.argv[2] == "forbid":
    sfrj.loop._simulate = traced          # what jax.jit would trace: never called when loaded
import campaigns
c = campaigns.run("mc-alpha-eta", out=sys.argv[1], cases=8, chunk=8, steps=80, progress=False)
print(json.dumps(c.cases[["final_abs_error_N", "max_plant_residual", "bound_lo_thrust_N",
                          "thrust_min_N"]].to_numpy().tolist()))
"""


def test_second_process_skips_tracing_too(tmp_path):
    """The executable store (campaigns/jaxcache.py): the first process stores the compiled loop,
    a second one runs it without tracing the loop at all (its Python body is replaced by one that
    raises), bitwise the same numbers; a damaged entry is compiled afresh."""
    import jax

    if jax.device_count() < 2:
        pytest.skip("the store keeps programs split over several devices only")
    env = dict(os.environ, SFRJ_CACHE_DIR=str(tmp_path / "cache"))

    def run(name, mode):
        p = subprocess.run([sys.executable, "-c", NO_TRACE, str(tmp_path / name), mode],
                           env=env, capture_output=True, text=True, timeout=600)
        return p

    first = run("a", "trace")
    assert first.returncode == 0, first.stderr
    stored = sorted((tmp_path / "cache" / "executables").glob("*.exe"))
    assert len(stored) == 1                      # the loop (split over 2 devices; one-device
    #                                              programs are not stored)
    second = run("b", "forbid")
    assert second.returncode == 0, second.stderr
    assert json.loads(second.stdout) == json.loads(first.stdout)
    for f in stored:
        f.write_bytes(b"not an executable")
    third = run("c", "trace")                    # damaged: compiled again, same numbers
    assert third.returncode == 0, third.stderr
    assert json.loads(third.stdout) == json.loads(first.stdout)
    assert all(f.stat().st_size > 1000 for f in stored)   # and stored again
