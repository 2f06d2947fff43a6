"""JAX's persistent compilation cache for the campaign layer (CLI, API, runner workers).

The batched loop takes ~8 s to compile on a 2-core CPU; every ``sfrj`` process, joblib or Dask
worker and notebook kernel would pay it again for the same shapes. With the cache on, a second
process loads the executable from disk instead (a 50-case campaign: 11.6 s -> 3.4 s in all).
The cache key covers the program, the JAX/XLA versions, the flags and the devices, so a code
change compiles afresh; results never depend on whether an executable came from the cache.

Where: ``SFRJ_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/sfrj/jax`` (``~/.cache/sfrj/jax``).
``SFRJ_JAX_CACHE=off`` disables it. A cache directory the user configured in JAX already is left
alone, and an unwritable location just leaves the cache off. Only programs that took at least
1 s to compile are stored (the loop, the envelope), at most 1 GiB in all (LRU).
``sfrj bench`` turns it off for its own timings, so its compile times are real compilations.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

MIN_COMPILE_S = 1.0
MAX_BYTES = 1 << 30


def cache_dir() -> Path:
    env = os.environ.get("SFRJ_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sfrj" / "jax"


def enable() -> Path | None:
    """Turn the persistent cache on (see the module docstring); the directory, or None."""
    import jax

    if os.environ.get("SFRJ_JAX_CACHE", "").lower() in ("0", "off", "false", "no"):
        return None
    if jax.config.jax_compilation_cache_dir:  # the user's own setting wins
        return Path(jax.config.jax_compilation_cache_dir)
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK):
            return None
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return path


# ----------------------------------------------------------------------------- executables
#
# The persistent cache above is keyed on the lowered program, so every process still traces and
# lowers the loop (1.4-1.8 s on 2 cores) before it finds the executable. The executable store
# below keys the *compiled* executable on what determines it without tracing (the source of the
# traced packages, the JAX/XLA versions and flags, the devices, the static configuration and the
# inputs' shapes, dtypes and tree), and a second process deserializes it directly
# (``jax.experimental.serialize_executable``): no tracing, no lowering, no compilation. The
# executable is the one ``jax.jit`` would run, so results are bitwise the same
# (tests/test_jaxcache.py).

#: packages whose source the stored executables are traced from (a change recompiles)
TRACED_PACKAGES = ("sfrj", "surrogate")
#: executables kept (the least recently used beyond this are removed; ~4 MB each)
MAX_EXECUTABLES = 32

#: compiled executables this process keeps in memory (least recently used evicted beyond this;
#: ``SFRJ_EXE_MEMO`` overrides). The bound is what keeps a long process alive: an XLA CPU
#: executable of the batched loop maps ~900 memory regions (its JIT code and data sections:
#: 8 executables took a process from ~500 to ~8,400 entries of /proc/self/maps, and dropping
#: them returned it to ~1,000), and Linux refuses new mappings beyond ``vm.max_map_count``
#: (65,530 by default). An unbounded memo ran the adaptation study into "LLVM compilation error:
#: Cannot allocate memory" and SIGSEGV/SIGABRT after ~70 executables, which is also the most
#: likely cause of the SIGSEGV in ``backend_compile_and_load`` of one long pytest process
#: (tests/run_files.py). An evicted executable is compiled again on its next use (from JAX's
#: persistent cache, or the executable store): the same program, so the same results.
MEMO_MAX = int(os.environ.get("SFRJ_EXE_MEMO", "24"))

_memo: OrderedDict = OrderedDict()


def executables_dir() -> Path | None:
    """Where compiled executables are stored: ``cache_dir()/executables`` with
    ``SFRJ_EXEC_STORE=on``; None by default, when the cache is off (``SFRJ_JAX_CACHE=off``) or
    the place is unwritable.

    Opt-in (experimental): it needs private JAX APIs (``jax.experimental.serialize_executable``
    and a reset of ``jax._src.compilation_cache``), and a one-device executable crashed after
    deserializing on jaxlib 0.10.2 while it was developed; JAX's own persistent cache, the
    default, saves the compilation but not the tracing (~2 s of a warm campaign here)."""
    if os.environ.get("SFRJ_EXEC_STORE", "").lower() not in ("1", "on", "true", "yes"):
        return None
    if os.environ.get("SFRJ_JAX_CACHE", "").lower() in ("0", "off", "false", "no"):
        return None
    path = cache_dir() / "executables"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


def _source_hash() -> str:
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        import hashlib
        import importlib.util

        h = hashlib.sha256()
        for pkg in TRACED_PACKAGES:
            root = Path(importlib.util.find_spec(pkg).origin).parent
            for f in sorted(root.rglob("*.py")):
                h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


_SOURCE_HASH: str | None = None


def _key(fn, args: tuple, static: tuple[int, ...]) -> str:
    import hashlib

    import jax
    import jaxlib
    import numpy as np

    dyn = [a for i, a in enumerate(args) if i not in static]
    leaves, tree = jax.tree_util.tree_flatten(dyn)
    dev = jax.devices()
    parts = [
        "sfrj-exe-3", _source_hash(), jax.__version__, jaxlib.__version__,
        dev[0].platform, dev[0].client.platform_version, repr([str(d) for d in dev]),
        os.environ.get("XLA_FLAGS", ""), repr(jax.config.jax_enable_x64),
        getattr(fn, "__module__", ""), getattr(fn, "__qualname__", repr(fn)),
        repr([args[i] for i in static]), str(tree),
        repr([(np.shape(x), str(x.dtype if hasattr(x, "dtype") else np.result_type(x)),
               type(x).__name__) for x in leaves]),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:40]


def compiled(fn, args: tuple, static: tuple[int, ...] = (), *, store: bool = True):
    """``fn`` (a ``jax.jit`` function) compiled for ``args``, as a callable of the arguments at
    the positions not in ``static``: from this process's memo, else the executable store (see
    above), else compiled now (with JAX's persistent cache bypassed, so that the executable is a
    fresh one that can be serialized) and stored. Without a store, or with ``store=False`` (the
    caller knows the program runs on one device of several, which this store does not keep: see
    :func:`_store`): ``fn.lower(...).compile()`` (JAX's persistent cache as usual).
    """
    key = _key(fn, args, static)
    if key in _memo:
        _memo.move_to_end(key)
        return _memo[key]
    where = executables_dir() if store else None
    path = where / f"{key}.exe" if where is not None else None
    exe = _load(path) if path is not None else None
    if exe is None:
        if path is None:
            exe = fn.lower(*args).compile()
        else:
            exe, fresh = _compile_bypassing_cache(fn, args)
            if fresh:
                _store(path, exe)
    _memo[key] = exe
    while len(_memo) > max(MEMO_MAX, 1):
        _memo.popitem(last=False)
    return exe


def map_count() -> int | None:
    """Memory mappings of this process (lines of ``/proc/self/maps``; None where unreadable)."""
    try:
        with open("/proc/self/maps", "rb") as fh:
            return sum(1 for _ in fh)
    except OSError:
        return None


def max_map_count() -> int:
    """Linux's limit on a process's mappings (``vm.max_map_count``; 65,530 if unreadable)."""
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return 65530


def release_if_crowded(share: float = 0.5) -> bool:
    """:func:`release` only when this process holds more than ``share`` of the mappings Linux
    allows it (see :data:`MEMO_MAX`): a long run (the adaptation study) keeps its few programs
    across its campaigns, which now share them, and still never reaches the limit. True if it
    released."""
    n = map_count()
    if n is None or n < share * max_map_count():
        return False
    release()
    return True


def release() -> None:
    """Drop every executable this process keeps (the memo and JAX's own caches): their memory
    mappings go back to the system (see :data:`MEMO_MAX`)."""
    import gc

    import jax

    _memo.clear()
    jax.clear_caches()
    gc.collect()


def _compile_bypassing_cache(fn, args):
    """``(fn.lower(*args).compile(), fresh)``: compiled with JAX's persistent cache off, so that
    ``fresh`` (the executable never went through that cache, and can be serialized whole).

    An executable that JAX's cache wrote or loaded serializes without its object code (running
    it after loading fails or crashes), and JAX decides whether to use its cache once per process
    (``compilation_cache.is_cache_used``, memoized): hence the flag off *and* that decision reset,
    around this compile only, then both restored."""
    import jax

    try:
        from jax._src import compilation_cache as cc
    except ImportError:  # another JAX layout: compile as usual, store nothing
        return fn.lower(*args).compile(), False
    was = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    cc.reset_cache()
    try:
        fresh = not cc.is_cache_used(jax.devices()[0].client)
        exe = fn.lower(*args).compile()
    finally:
        jax.config.update("jax_enable_compilation_cache", was)
        cc.reset_cache()
    return exe, fresh


def _load(path: Path):
    """The executable stored at ``path``, or None (absent, damaged, or from another build)."""
    import pickle

    import jax

    try:
        blob = path.read_bytes()
    except OSError:
        return None
    try:
        from jax.experimental import serialize_executable

        payload, in_tree, out_tree, device_ids = pickle.loads(blob)
        by_id = {d.id: d for d in jax.devices()}
        exe = serialize_executable.deserialize_and_load(
            payload, in_tree, out_tree, execution_devices=[by_id[i] for i in device_ids])
    except Exception:  # noqa: BLE001 - any failure: compile afresh (and overwrite it)
        return None
    try:
        os.utime(path)  # least recently used goes first
    except OSError:
        pass
    return exe


def _store(path: Path, exe) -> None:
    """Write ``exe`` atomically (a temporary name, then rename); trim the store to
    :data:`MAX_EXECUTABLES`. A failure only means the next process compiles again."""
    import pickle
    import tempfile

    try:
        import jax
        from jax.experimental import serialize_executable

        # the devices it runs on, in its order. Only programs split over every device (of
        # several) are stored: a one-device program of a multi-device process was seen to crash
        # after loading (the loop at 4 cases, jaxlib 0.10.2 CPU), and one-device processes are
        # not tested here; those compile as before.
        devices = exe._executable._unloaded_executable.device_list
        if not 1 < len(devices) == jax.device_count():
            return
        blob = pickle.dumps((*serialize_executable.serialize(exe), [d.id for d in devices]))
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".exe")
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        files = sorted(path.parent.glob("*.exe"), key=lambda p: p.stat().st_mtime)
        for old in files[:-MAX_EXECUTABLES]:
            old.unlink(missing_ok=True)
    except Exception:  # noqa: BLE001 - an unserializable executable, a full disk: not stored
        try:
            os.unlink(tmp)
        except (OSError, UnboundLocalError):
            pass
