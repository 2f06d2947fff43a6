"""Run a campaign in chunks on a backend, into a results store; resume what is missing.

Backends (the same results on each; a case depends on (seed, case id) only):

``local``   in this process, one engine call per chunk;
``joblib``  loky worker processes (fork + exec: JAX is multithreaded, so never a bare fork);
``dask``    a ``dask.distributed`` client: ``--scheduler ADDR``, or a ``LocalCluster`` of worker
            processes on loopback (127.0.0.1) when no address is given.

A worker process that dies (killed, out of memory) loses only the chunks it held: the joblib
backend raises ``TerminatedWorkerError`` and the runner reruns every chunk not yet written on a
fresh pool (at most :data:`WORKER_RETRIES` times); dask reschedules the task on another worker by
itself (and the runner retries after ``KilledWorker``). Chunks already written are never rerun, so
nothing is duplicated.

Fault injection (tests, documented): ``SFRJ_FAULT_KILL_CHUNK=INDEX:MARKER`` makes the process
that computes chunk ``INDEX`` SIGKILL itself at the start of the chunk, once: it first creates the
file ``MARKER`` (exclusively), and a process that finds it there runs the chunk normally; without
``:MARKER`` it kills every process that tries the chunk. Unset, it costs one ``os.environ`` lookup
per chunk.

Adaptive stopping (a ``[stopping]`` table, campaigns.results.stopping, docs/studies.md §5): the chunks
run in case-id order, in waves (one chunk locally, one per worker on joblib and dask), and the
rule is checked after each chunk written on the contiguous prefix of written chunks; once it
holds no further wave is started, chunks beyond the stop point are dropped and the manifest
records ``stopped``. Resume goes on with the rule, or does nothing once stopped.

Each chunk is padded to the spec's chunk size (repeating its last case under spare case ids beyond
the campaign, then dropped) so the engine compiles one batch shape per campaign, whatever the last
chunk's size. Only this process writes to the store, chunk by chunk as results arrive, so a kill
loses at most the chunks in flight.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator

import numpy as np

from .. import specs as specmod
from ..core import memory
from ..core.errors import BadInput, counted
from ..core.memory import chunk_for
from ..model.controllers import file_hash, require
from ..model.plant_inputs import user_table
from ..results.stopping import Stopper, complete
from ..results.store import Store, StoreError, now, read_parquet_verified
from ..sampling.cases import check_draws
from . import engine
from .grid import compute_grid_chunk
from .pipeline import run_cases

BACKENDS = ("local", "joblib", "dask")
#: times the runner reruns the unwritten chunks after a worker process died
WORKER_RETRIES = 2
FAULT_KILL_CHUNK = "SFRJ_FAULT_KILL_CHUNK"


class RunError(RuntimeError):
    """A run that could not finish (the CLI exits 1 with this one-line message)."""


def _fault_kill(index: int) -> None:
    """The ``SFRJ_FAULT_KILL_CHUNK=INDEX:MARKER`` hook (module docstring)."""
    hook = os.environ.get(FAULT_KILL_CHUNK)
    if not hook:
        return
    which, _, marker = hook.partition(":")
    if int(which) != index:
        return
    if not marker:                                  # no marker: every time (a doomed chunk)
        import signal

        os.kill(os.getpid(), signal.SIGKILL)
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return                                      # killed once already: run normally
    os.write(fd, f"{os.getpid()}\n".encode())
    os.close(fd)
    import signal

    os.kill(os.getpid(), signal.SIGKILL)


def table_hash(spec: dict) -> str:
    """The equilibrium table's hash (:func:`campaigns.execution.engine.table_hash`), recorded in the
    manifest so that resume notices a changed table."""
    return engine.table_hash(spec)


def compute_chunk(spec: dict, index: int, pad: bool = True):
    """Sample, simulate and analyze chunk ``index``: ``(index, cases, histories | None)``.

    A pure function of (spec, index): this is what runs on every backend.
    """
    _fault_kill(index)

    require(spec["controller"])  # a worker: the user controller its parent process loaded
    if spec.get("grid"):  # a grid's chunk: cells grouped by their static configuration
        return compute_grid_chunk(spec, index, pad=pad)
    ids = np.asarray(spec.chunk_case_ids(index), dtype=np.int64)
    # one batch shape per campaign: every chunk padded to the full chunk size (or to the whole
    # campaign when it is smaller than one chunk)
    size = min(spec["chunk"], spec["cases"]) if pad else None
    cases, hist = run_cases(spec, ids, size=size, keep_histories=spec["histories"] == "all",
                            label=f"chunk {index}")
    return index, cases, hist


# ----------------------------------------------------------------------------- backends


def _iter_local(spec, missing) -> Iterator:
    for i in missing:
        yield compute_chunk(spec, i)


def _iter_joblib(spec, missing, jobs) -> Iterator:
    from joblib import Parallel, delayed

    n_jobs = jobs or min(len(missing), os.cpu_count() or 1)
    par = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")
    yield from par(delayed(compute_chunk)(spec, i) for i in missing)


def _iter_dask(spec, missing, jobs, scheduler, next_wave=None) -> Iterator:
    import logging

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise BadInput("--scheduler", scheduler, f"a reachable dask scheduler ({exc})") from None
    else:
        cluster = LocalCluster(n_workers=jobs or min(len(missing), os.cpu_count() or 1),
                               threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        # next_wave (adaptive stopping): the chunks of each wave, asked for once the previous
        # wave was consumed, until it returns []
        for wave in ([missing] if next_wave is None else iter(next_wave, [])):
            futures = [client.submit(compute_chunk, spec, i, pure=False) for i in wave]
            for fut in as_completed(futures):
                yield fut.result()
                fut.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _iter_waves(spec, missing, backend, jobs, scheduler, todo) -> Iterator:
    """Adaptive stopping: the chunks in case-id order, in waves of one chunk (local) or of as
    many as there are workers (``jobs``, else min(chunks, CPUs)); each wave is taken from
    ``todo()`` (the chunks still wanted, in order) once the previous one was consumed (written),
    so the stopping rule acts between waves and no chunk beyond the stop point is started."""
    width = 1 if backend == "local" else (jobs or min(len(missing), os.cpu_count() or 1))
    submitted: set[int] = set()

    def next_wave() -> list[int]:
        wave = [i for i in todo() if i not in submitted][:width]
        submitted.update(wave)
        return wave

    if backend == "dask":
        yield from _iter_dask(spec, missing, jobs, scheduler, next_wave=next_wave)
        return
    for wave in iter(next_wave, []):
        yield from (_iter_local(spec, wave) if backend == "local"
                    else _iter_joblib(spec, wave, width))


def _worker_lost(backend: str) -> tuple[type[BaseException], ...]:
    """The exceptions by which a backend reports a dead worker process."""
    out: list = []
    if backend == "joblib":
        from joblib.externals.loky.process_executor import TerminatedWorkerError

        out.append(TerminatedWorkerError)
    elif backend == "dask":
        from distributed import KilledWorker

        out.append(KilledWorker)
    return tuple(out)


def _results(spec, missing, backend, jobs, scheduler) -> Iterator:
    if backend == "local":
        return _iter_local(spec, missing)
    if backend == "joblib":
        return _iter_joblib(spec, missing, jobs)
    if backend == "dask":
        return _iter_dask(spec, missing, jobs, scheduler)
    raise BadInput("--backend", backend, "one of " + ", ".join(BACKENDS))


# ----------------------------------------------------------------------------- campaign


def prepare(spec: dict, out, *, resume_only: bool = False) -> tuple[Store, dict, list[int]]:
    """Open (or create) the store for ``spec``; return (store, manifest, missing chunk indices).

    Refuses (StoreError, exit 2) a directory holding another spec or another table, and a
    non-empty directory that is not a campaign.
    """
    store = Store(out)
    th = table_hash(spec)

    ch = file_hash(spec["controller"])
    sh = specmod.spec_hash(spec)
    if store.exists():
        manifest = store.read_manifest()
        if manifest.get("spec_hash") != sh:
            stored = manifest.get("spec") if isinstance(manifest.get("spec"), dict) else {}
            diff = specmod.spec_diff(stored, spec)
            what = ", ".join(diff[:5]) + (", ..." if len(diff) > 5 else "") if diff else "hash"
            raise StoreError(store.root, f"holds a campaign with another spec (differs in: "
                             f"{what})", "use a new --out, or the same spec")
        if manifest.get("table_hash") != th:
            raise StoreError(store.root, "was run with another equilibrium table "
                             f"(stored {manifest.get('table_hash')}, now {th})",
                             "use a new --out to run with this table")
        if manifest.get("controller_hash") != ch:
            raise StoreError(store.root, f"was run with another controller file "
                             f"(stored {manifest.get('controller_hash')}, now {ch})",
                             "use a new --out to run with this file")
    elif resume_only:
        raise StoreError(store.root, "not a campaign results directory (no manifest.json)",
                         "run `sfrj campaign run NAME --out DIR` first")
    else:
        manifest = store.create(spec, th, spec.convergence_text)
        if ch is not None:  # recorded only for a controller file (older manifests unchanged)
            manifest["controller_hash"] = ch
            store.write_manifest(manifest)
    store.remove_temporaries()
    done, bad = store.scan(spec, verify=True)
    for i, problem in bad.items():
        sys.stderr.write(f"sfrj: chunk {i:05d} {problem}: rerunning it\n")
        store.remove_chunk(i)
    missing = [i for i in range(spec.n_chunks) if i not in set(done)]
    manifest["chunks_done"] = sorted(done)
    manifest["complete"] = not missing
    return store, manifest, missing


def resolve_chunk(spec: dict, out, *, backend: str = "local", jobs: int | None = None) -> dict:
    """Fix ``chunk = "auto"``: the chunk an existing campaign in ``out`` was created with (so
    that resume and continued runs keep the same chunk boundaries and spec hash), else
    :func:`campaigns.core.memory.chunk_for` the case count and the memory available now (one chunk
    when the campaign fits, else equal chunks of up to 2000 cases)."""
    if spec.get("chunk") != "auto":
        return spec
    # adaptive stopping: the rule acts after every chunk, so auto chunks are stopping.every
    # cases (docs/studies.md §5), or fewer where the memory says so
    every = spec["stopping"]["every"] if "stopping" in spec else None
    store = Store(out)
    if store.exists():
        try:
            stored = store.read_manifest().get("spec", {}).get("chunk")
        except StoreError:
            stored = None
        if isinstance(stored, int):
            return spec.replace(chunk=stored)

    workers = 1 if backend == "local" else (jobs or os.cpu_count() or 1)
    chunk = chunk_for(spec["cases"], spec["steps"], spec["histories"], jobs=workers)
    if every is not None:
        chunk = min(chunk, every)
    return spec.replace(chunk=chunk)


def check_disk(spec: dict, out, n_cases: int, *, progress: bool = False) -> None:
    """Refuse (BadInput, exit 2) a run whose output cannot fit on the disk holding ``out``:
    ``n_cases`` cases still to write, estimated by :func:`campaigns.core.memory.output_bytes`,
    against :func:`campaigns.core.memory.free_bytes`. With ``progress``, print the estimate."""
    need = memory.output_bytes(n_cases, spec["steps"], spec["histories"])
    free = memory.free_bytes(out)
    if progress:
        sys.stderr.write(f"sfrj: {spec['name']}: {counted(n_cases, 'case')} in chunks of {spec['chunk']}, "
                         f"about {memory.format_bytes(need)} of Parquet into {out} ({memory.format_bytes(free)} free)\n")
    if need <= free:
        return
    where = f"would write about {memory.format_bytes(need)} to {out}, where {memory.format_bytes(free)} are free"
    lean = memory.output_bytes(n_cases, spec["steps"], "none")
    if spec["histories"] == "all" and lean <= free:
        raise BadInput("histories", "all", f"'none' (--histories none: about {memory.format_bytes(lean)}), "
                       f"or an --out with more room: {counted(n_cases, 'case')} with histories {where}")
    most = max(free // max(memory.output_bytes(1, spec["steps"], spec["histories"]), 1), 0)
    raise BadInput("cases", spec["cases"], f"at most about {most} more cases here, or an "
                   f"--out with more room: {counted(n_cases, 'case')} {where}")


def _workers(spec: dict, backend: str, jobs: int | None) -> int:
    """Worker processes that hold a chunk at the same time (the memory check's multiplier)."""
    if backend == "local":
        return 1
    return max(1, min(jobs or os.cpu_count() or 1, spec.n_chunks))


def check_memory(spec: dict, *, workers: int = 1, available: int | None = None) -> None:
    """Refuse (BadInput, exit 2) a run whose chunks cannot fit in the memory available now:
    ``workers`` x (:data:`campaigns.core.memory.BASE_BYTES` + chunk x
    :func:`campaigns.core.memory.bytes_per_case`) against :func:`campaigns.core.memory.available_bytes`,
    naming the estimate, the memory available and the input that changes it (``chunk``,
    ``histories``, ``steps``)."""
    avail = memory.available_bytes() if available is None else int(available)
    steps, chunk = int(spec["steps"]), int(spec["chunk"])
    per_case = memory.bytes_per_case(steps, spec["histories"])
    need = workers * (memory.BASE_BYTES + chunk * per_case)
    if need <= avail:
        return
    where = (f"{workers} worker(s) x a chunk of {chunk} cases x {steps} steps need about "
             f"{memory.format_bytes(need)} of memory, {memory.format_bytes(avail)} are available")
    room = avail / workers - memory.BASE_BYTES
    most = int(room // per_case) if room > 0 else 0
    if most >= 1:
        raise BadInput("chunk", chunk, f"at most {most} cases per chunk here (--chunk N, or "
                       f"chunk = \"auto\"): {where}")
    if spec["histories"] == "all" and room > memory.bytes_per_case(steps, "none"):
        raise BadInput("histories", "all", f"'none' (--histories none), or fewer steps: {where}")
    most_steps = int(room // memory.bytes_per_case(1, "none")) if room > 0 else 0
    raise BadInput("steps", steps, f"at most about {most_steps} steps per case here "
                   f"(histories none, one case per chunk): {where}")


def run_spec(spec: dict, out, *, backend: str = "local", jobs: int | None = None,
             scheduler: str | None = None, progress: bool = True,
             resume_only: bool = False) -> Store:
    """Run (or continue) the resolved ``spec`` into ``out``; return the store.

    Parameters
    ----------
    spec : dict
        Resolved spec (:func:`campaigns.specs.spec.resolve`).
    out : path
        Results directory: created, or continued when it holds the same spec and table.
    backend : {"local", "joblib", "dask"}
    jobs : int, optional
        Worker processes (joblib, dask LocalCluster); default min(missing chunks, CPUs).
    scheduler : str, optional
        dask scheduler address; default a LocalCluster on 127.0.0.1.
    progress : bool
        tqdm bar with ETA on stderr.
    """
    if backend not in BACKENDS:
        raise BadInput("--backend", backend, "one of " + ", ".join(BACKENDS))
    if jobs is not None and jobs < 1:
        raise BadInput("--jobs", jobs, "an integer >= 1")
    spec = resolve_chunk(spec, out, backend=backend, jobs=jobs)
    # sizes first (memory, then disk): a size the machine cannot hold is refused before any
    # work, before the draws of a huge campaign are checked
    check_memory(spec, workers=_workers(spec, backend, jobs))
    if resume_only and not Store(out).exists():
        raise StoreError(out, "not a campaign results directory (no manifest.json)",
                         "run `sfrj campaign run NAME --out DIR` first")
    fresh = not Store(out).exists()
    if fresh:                              # the whole output must fit: before the store exists
        check_disk(spec, out, spec["cases"], progress=progress)
    check_draws(spec)                      # bad draws are bad input: before anything is written
    check_table(spec)                      # a damaged table file too
    with Store(out).lock():
        return _run_locked(spec, out, backend=backend, jobs=jobs, scheduler=scheduler,
                           progress=progress, resume_only=resume_only, checked=fresh)


def check_table(spec: dict) -> None:
    """Refuse (BadInput, exit 2) a shipped table file that fails its checks, before the store
    is touched (also ``sfrj campaign validate``'s)."""
    if spec["equilibrium"] != "table":
        return
    from surrogate.table import TableError, default_table, default_table_path

    path = spec.get("table")
    try:
        default_table() if path is None else user_table(path)
    except TableError as exc:
        raise BadInput("table", str(path or default_table_path()), f"a valid table file "
                       f"({exc}); rebuild it with `sfrj table build`") from None


def _run_locked(spec, out, *, backend, jobs, scheduler, progress, resume_only,
                checked) -> Store:
    store, manifest, missing = prepare(spec, out, resume_only=resume_only)
    stopper = _stopper(spec, store, manifest) if "stopping" in spec else None
    if stopper is not None:
        missing = [i for i in missing if stopper.wanted(i)]
    if not checked and missing:             # a continued campaign: what is still to write
        check_disk(spec, out, sum(len(spec.chunk_case_ids(i)) for i in missing),
                   progress=progress)
    done = set(manifest["chunks_done"])
    manifest.setdefault("runs", []).append({"started": now(), "backend": backend,
                                            "chunks_missing": len(missing)})
    store.write_manifest(manifest)
    if not missing:
        return store
    from tqdm import tqdm

    n_done_cases = sum(len(spec.chunk_case_ids(i)) for i in done)
    bar = tqdm(total=spec["cases"], initial=n_done_cases, unit="case", file=sys.stderr,
               disable=not progress, desc=spec["name"], dynamic_ncols=True)
    lost = _worker_lost(backend)
    pending = list(missing)
    try:
        for attempt in range(WORKER_RETRIES + 1):
            try:
                # a copy: the backend iterates over it while written chunks leave `pending`
                results = (_results(spec, list(pending), backend, jobs, scheduler)
                           if stopper is None else
                           _iter_waves(spec, list(pending), backend, jobs, scheduler,
                                       lambda: pending))  # noqa: B023 - the current list
                for index, cases, hist in results:
                    if stopper is not None and index not in pending:
                        continue               # beyond the stop point: not in the sample
                    store.write_chunk(index, cases, hist)
                    done.add(index)
                    pending = [i for i in pending if i != index]
                    if stopper is not None:
                        stopper.add(index, cases["converged"])
                        if stopper.advance() is not None:
                            pending = [i for i in pending if stopper.wanted(i)]
                            done = _apply_stop(stopper, store, manifest, done)
                    manifest["chunks_done"] = sorted(done)
                    manifest["complete"] = _complete(spec, manifest, done)
                    store.write_manifest(manifest)
                    bar.update(len(cases))
                break
            except lost as exc:
                what = " ".join(str(exc).split())[:200]
                if attempt == WORKER_RETRIES:
                    raise RunError(f"a worker process died {attempt + 1} times ({what}); "
                                   f"{len(pending)} chunks not written: run `sfrj campaign "
                                   f"resume {store.root}` to finish") from None
                sys.stderr.write(f"sfrj: a worker process died ({type(exc).__name__}); "
                                 f"rerunning the {len(pending)} unwritten chunks\n")
    finally:
        bar.close()
    if pending:  # a backend that ended without an error but without every chunk
        raise RunError(f"the {backend} backend returned without chunks {pending[:10]}; run "
                       f"`sfrj campaign resume {store.root}` to finish")
    manifest["runs"][-1]["finished"] = now()
    store.write_manifest(manifest)
    return store


# ----------------------------------------------------------------------------- adaptive stopping


def _complete(spec: dict, manifest: dict, done) -> bool:
    return complete(spec, manifest, done)


def _stopper(spec: dict, store: Store, manifest: dict):
    """The stopping rule's state for a run of a ``[stopping]`` spec (campaigns.results.stopping): the
    chunks present counted, the rule checked on their prefix (an interrupted run goes on where
    it was; a stop recorded in the manifest stands), and a stop applied to the store."""
    stopped = manifest.get("stopped") if isinstance(manifest.get("stopped"), dict) else None
    stopper = Stopper(spec, stopped)
    done = set(manifest["chunks_done"])
    for i in sorted(done):
        conv = read_parquet_verified(store.chunk_path("cases", i), columns=["converged"])
        stopper.add(i, conv.column("converged").to_numpy(zero_copy_only=False))
    stopper.advance()
    if stopper.stopped is not None:
        done = _apply_stop(stopper, store, manifest, done)
    manifest["chunks_done"] = sorted(done)
    manifest["complete"] = _complete(spec, manifest, done)
    return stopper


def _apply_stop(stopper, store: Store, manifest: dict, done: set) -> set:
    """Remove the chunks beyond the stop point (then record the stop in ``manifest``, which the
    caller writes); return the chunks done that remain."""
    b = int(stopper.stopped["chunks"])
    for i in sorted(i for i in done if i >= b):
        store.remove_chunk(i)
    manifest["stopped"] = stopper.stopped
    return {i for i in done if i < b}
