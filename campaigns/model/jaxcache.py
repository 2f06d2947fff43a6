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

from ..core.atomic import atomic_write_bytes

MIN_COMPILE_S = 1.0
MAX_BYTES = 1 << 30


def _off(name: str) -> bool:
    """Whether the environment variable ``name`` turns something off (0, off, false, no)."""
    return os.environ.get(name, "").lower() in ("0", "off", "false", "no")


def cache_dir() -> Path:
    env = os.environ.get("SFRJ_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sfrj" / "jax"


def enable() -> Path | None:
    """Turn the persistent cache on (see the module docstring); the directory, or None."""
    import jax

    if _off("SFRJ_JAX_CACHE"):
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
# lowers the loop (3-4 s of a warm campaign on 2 cores) before it finds the executable. The
# exported programs below skip that with JAX's supported serialization, ``jax.export``: the
# first process exports the jitted program (its StableHLO, the static arguments baked in) and
# stores it under a key of what determines it without tracing (the source of the traced
# packages, the JAX/XLA versions and flags, the devices, the static configuration and the
# inputs' shapes, dtypes and tree); a later process deserializes and compiles it, which the
# persistent cache turns into a load. The program is the one ``jax.jit`` would compile, so the
# numbers are bitwise the same (tests/test_jaxcache.py). (It replaces an opt-in store of
# compiled executables that relied on private JAX APIs and crashed on one-device programs.)

#: packages whose source the stored executables are traced from (a change recompiles)
TRACED_PACKAGES = ("sfrj", "surrogate")
#: exported programs kept (the least recently used beyond this are removed)
MAX_EXPORTS = 64

#: compiled executables this process keeps in memory (least recently used evicted beyond this;
#: ``SFRJ_EXE_MEMO`` overrides). The bound is what keeps a long process alive: an XLA CPU
#: executable of the batched loop maps ~900 memory regions (its JIT code and data sections:
#: 8 executables took a process from ~500 to ~8,400 entries of /proc/self/maps, and dropping
#: them returned it to ~1,000), and Linux refuses new mappings beyond ``vm.max_map_count``
#: (65,530 by default). An unbounded memo ran the adaptation study into "LLVM compilation error:
#: Cannot allocate memory" and SIGSEGV/SIGABRT after ~70 executables, which is also the most
#: likely cause of the SIGSEGV in ``backend_compile_and_load`` of one long pytest process
#: (tests/run_files.py). An evicted executable is compiled again on its next use (from JAX's
#: persistent cache, or its exported program): the same program, so the same results.
MEMO_DEFAULT = 24


def _memo_max() -> int:
    """``SFRJ_EXE_MEMO``: an integer in [1, 1000]; anything else is ignored with a warning naming
    the variable and its range (as ``SFRJ_CPU_DEVICES``), not a traceback at import. Not shared
    with sfrj/__init__.py's parser of that variable: importing ``sfrj`` imports JAX, which this
    module (imported by the CLI's plant commands at start-up) does not."""
    env = os.environ.get("SFRJ_EXE_MEMO", "").strip()
    if not env:
        return MEMO_DEFAULT
    try:
        n = int(env)
    except ValueError:
        n = 0
    if not 1 <= n <= 1000:
        import warnings

        warnings.warn(f"SFRJ_EXE_MEMO={env!r} ignored: allowed an integer in [1, 1000]; using "
                      f"{MEMO_DEFAULT}", stacklevel=2)
        return MEMO_DEFAULT
    return n


MEMO_MAX = _memo_max()

_memo: OrderedDict = OrderedDict()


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


def exports_dir() -> Path | None:
    """Where exported programs are stored: ``cache_dir()/exported`` while the persistent cache
    is on (not with ``SFRJ_JAX_CACHE=off`` or ``SFRJ_EXPORT=off``); None where unwritable."""
    if _off("SFRJ_JAX_CACHE") or _off("SFRJ_EXPORT"):
        return None
    path = cache_dir() / "exported"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


class _FromExport:
    """The compiled executable of an exported program, called like the jitted function on the
    non-static arguments (pytrees in, the original output pytree out)."""

    def __init__(self, exe, out_tree):
        self.exe, self.out_tree = exe, out_tree

    def __call__(self, *dyn):
        import jax

        return jax.tree_util.tree_unflatten(self.out_tree,
                                            self.exe(*jax.tree_util.tree_leaves(dyn)))


def _exported(fn, args: tuple, static: tuple[int, ...], path: Path):
    """``fn`` for ``args`` through its exported program at ``path`` (loaded, or exported now and
    stored): a :class:`_FromExport`, or None if this program cannot be exported here."""
    import pickle

    import jax

    dyn = [a for i, a in enumerate(args) if i not in static]
    leaves, in_tree = jax.tree_util.tree_flatten(dyn)
    try:
        exp_bytes, out_tree = pickle.loads(path.read_bytes())
        exp = jax.export.deserialize(exp_bytes)
        os.utime(path)  # least recently used goes first
    except Exception:  # noqa: BLE001 - absent, damaged or from another build: export afresh
        out = {}

        def flat(*xs):
            it = iter(jax.tree_util.tree_unflatten(in_tree, xs))
            full = [args[i] if i in static else next(it) for i in range(len(args))]
            res, out["tree"] = jax.tree_util.tree_flatten(fn(*full))
            return tuple(res)

        try:
            exp = jax.export.export(jax.jit(flat))(*leaves)
            out_tree = out["tree"]
            _write_export(path, pickle.dumps((exp.serialize(), out_tree)))
        except Exception:  # noqa: BLE001 - not exportable (a custom call, ...): the usual path
            return None
    call = jax.jit(exp.call)
    if exp.nr_devices > 1:  # a program split over devices runs on as many (a mesh of them)
        # (its inputs whole on each: the program splits them itself, shard_map; its outputs
        # left split along their first axis, as the program made them, not gathered onto
        # every device: that copy cost the loop ~25 %)
        import numpy as np
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        devices = jax.devices()
        if len(devices) < exp.nr_devices:
            return None
        mesh = Mesh(np.array(devices[:exp.nr_devices]), ("devices",))
        whole = NamedSharding(mesh, PartitionSpec())
        split = NamedSharding(mesh, PartitionSpec("devices"))
        outs = tuple(split if a.ndim and a.shape[0] % exp.nr_devices == 0 else whole
                     for a in exp.out_avals)
        call = jax.jit(exp.call, in_shardings=whole, out_shardings=outs)
    return _FromExport(call.lower(*leaves).compile(), out_tree)


def _write_export(path: Path, blob: bytes) -> None:
    """Write an export atomically (campaigns.core.atomic) and keep the newest MAX_EXPORTS; a
    failure only means the next process exports again."""
    try:
        atomic_write_bytes(path, blob)
        files = sorted(path.parent.glob("*.export"), key=lambda p: p.stat().st_mtime)
        for old in files[:-MAX_EXPORTS]:
            old.unlink(missing_ok=True)
    except OSError:
        pass


def compiled(fn, args: tuple, static: tuple[int, ...] = (), *, export: bool = True):
    """``fn`` (a ``jax.jit`` function) compiled for ``args``, as a callable of the arguments at
    the positions not in ``static``: from this process's memo, else through its exported
    program (:func:`_exported`: loaded from :func:`exports_dir` when a process exported it
    before, so no tracing), else (``export=False``, no exports folder, or a program that cannot
    be exported) ``fn.lower(...).compile()``. JAX's persistent cache serves the compilation in
    every case; the numbers are the same whichever way."""
    key = _key(fn, args, static)
    if key in _memo:
        _memo.move_to_end(key)
        return _memo[key]
    where = exports_dir() if export else None
    exe = _exported(fn, args, static, where / f"{key}.export") if where is not None else None
    if exe is None:
        exe = fn.lower(*args).compile()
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
