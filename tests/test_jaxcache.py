"""The persistent compilation cache of the campaign layer (campaigns/model/jaxcache.py): a second
process finds the compiled loop on disk, and the numbers do not depend on where the executable
came from. Real processes, a real cache directory. The campaigns run the ``pi`` controller: the
cache and the exported programs handle every controller's loop alike (one ``jax.jit`` of
``sfrj.loop._simulate``), and ``pi``'s loop compiles in less than half ``dmac``'s time, which
each cold process here pays.

Hits and writes are counted with JAX's own monitoring events, in each process:
``/jax/compilation_cache/cache_hits`` (an executable loaded from the cache) and
``/jax/compilation_cache/cache_misses`` (recorded as a compiled executable is written to it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

SCRIPT = """
import json, sys, time
t0 = time.perf_counter()
import campaigns, jax
events = {}
jax.monitoring.register_event_listener(
    lambda event, **kw: events.__setitem__(event, events.get(event, 0) + 1))
c = campaigns.run("mc-alpha-eta", out=sys.argv[1], cases=8, chunk=8, steps=80, controller="pi",
                  progress=False)
print(json.dumps({"dir": jax.config.jax_compilation_cache_dir,
                  "numbers": c.cases[["final_abs_error_N", "max_plant_residual",
                                      "bound_lo_thrust_N"]].to_numpy().tolist(),
                  "hits": events.get("/jax/compilation_cache/cache_hits", 0),
                  "writes": events.get("/jax/compilation_cache/cache_misses", 0),
                  "wall": time.perf_counter() - t0}))
"""


def _run(tmp_path, name, **env):
    e = dict(os.environ, **env)
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / name)], env=e,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, f"rc={p.returncode}\nstderr:\n{p.stderr}"
    return json.loads(p.stdout.strip().splitlines()[-1])


def _entries(cache) -> set[str]:
    return {p.name for p in cache.iterdir()}


def test_second_process_loads_the_compiled_loop(tmp_path):
    cache = tmp_path / "cache"
    first = _run(tmp_path, "a", SFRJ_CACHE_DIR=str(cache))
    assert first["dir"] == str(cache)
    stored = _entries(cache)
    # a fresh cache: nothing found, the programs that took >= 1 s to compile (at least the
    # loop) written
    assert first["hits"] == 0 and first["writes"] >= 1, first
    assert stored, "the first process stored nothing"
    second = _run(tmp_path, "b", SFRJ_CACHE_DIR=str(cache))
    # the same programs again: every executable the first wrote is loaded, not compiled (a
    # program near the 1 s threshold may be written now that was not then, so writes are not
    # required to be 0); nothing of the first's entries is lost
    assert second["hits"] >= first["writes"], (first, second)
    assert _entries(cache) >= stored
    assert second["numbers"] == first["numbers"]  # bitwise: same executable either way
    off = _run(tmp_path, "c", SFRJ_CACHE_DIR=str(tmp_path / "unused"), SFRJ_JAX_CACHE="off")
    assert not off["dir"] and not (tmp_path / "unused").exists()
    assert off["hits"] == off["writes"] == 0, off
    assert off["numbers"] == first["numbers"]


NO_TRACE = """
import json, sys
import sfrj.loop
def traced(*a, **k):
    raise AssertionError("the loop was traced")
if sys.argv[2] == "forbid":
    sfrj.loop._simulate = traced          # what jax.jit would trace: never called when loaded
import campaigns
c = campaigns.run("mc-alpha-eta", out=sys.argv[1], cases=8, chunk=8, steps=80, controller="pi",
                  progress=False)
print(json.dumps(c.cases[["final_abs_error_N", "max_plant_residual", "bound_lo_thrust_N",
                          "thrust_min_N"]].to_numpy().tolist()))
"""


def test_second_process_skips_tracing_too(tmp_path):
    """The exported programs (campaigns/model/jaxcache.py, jax.export): the first process exports the
    loop it compiled, a second one runs it without tracing the loop at all (its Python body is
    replaced by one that raises), bitwise the same numbers; a damaged entry is exported
    afresh; with SFRJ_EXPORT=off nothing is exported."""
    env = dict(os.environ, SFRJ_CACHE_DIR=str(tmp_path / "cache"))

    def run(name, mode, **extra):
        p = subprocess.run([sys.executable, "-c", NO_TRACE, str(tmp_path / name), mode],
                           env={**env, **extra}, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout)

    first = run("a", "trace")
    stored = sorted((tmp_path / "cache" / "exported").glob("*.export"))
    assert len(stored) == 1                      # the loop
    assert run("b", "forbid") == first
    for f in stored:
        f.write_bytes(b"not an exported program")
    assert run("c", "trace") == first            # damaged: exported again, same numbers
    assert all(f.stat().st_size > 1000 for f in stored)   # and stored again
    off = tmp_path / "off"
    # the executables still come from the first's persistent cache (JAX's own setting wins,
    # campaigns/jaxcache.enable), so only the export is off: nothing exported under SFRJ_CACHE_DIR
    assert run("d", "trace", SFRJ_CACHE_DIR=str(off), SFRJ_EXPORT="off",
               JAX_COMPILATION_CACHE_DIR=str(tmp_path / "cache")) == first
    assert not list(off.glob("exported/*.export"))


def test_the_executable_memo_is_bounded_and_eviction_changes_no_number(monkeypatch):
    """The in-process memo keeps at most MEMO_MAX executables (least recently used evicted):
    each CPU executable maps memory regions, and an unbounded memo ran a long study past the
    kernel's vm.max_map_count (campaigns/model/jaxcache.py). An evicted executable, compiled again, gives
    bitwise the same numbers; release() drops every kept executable and its mappings."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from campaigns.model import jaxcache

    def maps() -> int:
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)

    f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * jnp.exp(-x)) @ jnp.cos(x))
    monkeypatch.setattr(jaxcache, "MEMO_MAX", 3)
    monkeypatch.setattr(jaxcache, "_memo", type(jaxcache._memo)())
    xs = [jnp.linspace(0.0, 1.0, n) for n in range(20, 30)]
    first = np.asarray(jaxcache.compiled(f, (xs[0],), export=False)(xs[0]))
    for x in xs[1:]:
        jaxcache.compiled(f, (x,), export=False)(x)
        assert len(jaxcache._memo) <= 3
    # the first shape was evicted: compiled again, the same bits
    again = np.asarray(jaxcache.compiled(f, (xs[0],), export=False)(xs[0]))
    assert again.tobytes() == first.tobytes()
    before = maps()
    jaxcache.release()
    assert len(jaxcache._memo) == 0 and maps() < before


def test_a_bad_memo_size_is_a_warning_not_a_traceback():
    """``SFRJ_EXE_MEMO``: a value that is not an integer in [1, 1000] is ignored with one
    warning naming the variable and its range (a real interpreter: it is read at import)."""
    import os
    import subprocess
    import sys

    code = "import campaigns.model.jaxcache as j; print(j.MEMO_MAX)"
    for value, want in (("abc", 24), ("0", 24), ("7", 7)):
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=120, env=dict(os.environ, SFRJ_EXE_MEMO=value))
        assert p.returncode == 0 and int(p.stdout.strip()) == want, p.stderr
        assert "Traceback" not in p.stderr
        assert (f"SFRJ_EXE_MEMO={value!r} ignored: allowed an integer in [1, 1000]" in p.stderr
                ) == (want == 24)
