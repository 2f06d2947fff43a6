"""Reliability of campaigns: injected faults with the real components, and determinism.

Faults (no mocks of JAX, Parquet or processes):

- a worker process SIGKILLed mid-chunk on the joblib (loky) and the dask backends, through the
  documented hook ``SFRJ_FAULT_KILL_CHUNK=INDEX:MARKER`` (campaigns/execution/runner.py): the process
  computing that chunk kills itself once; the run must rerun it and hold every case once;
- a full disk (a real tmpfs of a few hundred KB, where this machine lets root mount one) and a
  per-process file-size limit (``RLIMIT_FSIZE``: the kernel refuses writes past it, for root
  too, and CPython ignores SIGXFSZ so the write fails with EFBIG), mid-campaign: exit 1, one
  line, no temporary and no torn file; ``resume`` completes it;
- an unwritable output: a path below a regular file, a chmod 0o555 folder (for a root test
  process the command runs as an unprivileged user: root writes through chmod) and, with a
  tmpfs, a read-only filesystem;
- damaged chunk files: a flipped bit inside a history page (caught by the page CRCs), a missing
  history file, a truncated case file, a stray temporary, a damaged manifest.

Determinism: the same spec and seed give bit-identical case and history tables across two
separate runs, across backends, across chunk sizes (4 chunks of 2 vs one of 8: another compiled
batch shape) and across a resume after each fault above. The controller is ``dmac-paper``, the
most round-off-sensitive one
(tests/test_loop.py: its DARE amplifies 1e-16 reassociation differences to ~1e-6 in K).

Every engine run is a ``sfrj`` subprocess sharing the session's persistent JAX compilation cache
(tests/conftest.py ``env``), so each batch shape compiles once per session (results are bitwise
the same with or without it).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import KILL, assert_same_results, fill_disk, last_json, sfrj

from campaigns.api import load
from campaigns.cli import main
from campaigns.results.store import Store

N, CHUNK, STEPS = 8, 2, 40
BASE = ["mc-alpha-eta", "--cases", str(N), "--controller", "dmac-paper", "--set",
        f"steps={STEPS}", "--set", "convergence.window=10", "--no-progress"]


def run(env, out, *extra, **kw):
    return sfrj(env, "campaign", "run", *BASE, "--chunk", str(CHUNK), "--out", str(out), *extra,
                **kw)


@pytest.fixture(scope="module")
def ref(env, tmp_path_factory):
    """The reference: chunks of 2 cases, in-process backend, uninterrupted."""
    out = tmp_path_factory.mktemp("ref") / "ref"
    run(env, out)
    return out


def assert_no_debris(out):
    """No temporary anywhere, and every chunk file present is a sound, checksummed chunk."""
    st = Store(out)
    assert not [p for p in out.rglob(".tmp-*")], list(out.rglob(".tmp-*"))
    spec = st.read_manifest()["spec"]
    for i in range(4):
        if st.chunk_path("cases", i).exists():
            assert st.check_chunk(spec, i, verify=True) is None, i


def one_line(err: str) -> str:
    lines = [s for s in err.strip().splitlines() if s.startswith("sfrj:")]
    assert "Traceback" not in err and len(lines) >= 1, err
    return lines[-1]


# --- determinism -------------------------------------------------------------------------------
def test_two_separate_runs_are_bit_identical(ref, env, tmp_path):
    out = tmp_path / "again"
    run(env, out)
    assert_same_results(ref, out)
    # the manifests differ only in times (and nothing random sneaks into the spec)
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (ref, out))
    assert ma["spec_hash"] == mb["spec_hash"] and ma["table_hash"] == mb["table_hash"]


@pytest.fixture(scope="module")
def one_chunk(env, tmp_path_factory):
    """The same campaign as one batch of 8 instead of four of 2 (another compiled shape)."""
    out = tmp_path_factory.mktemp("one-chunk") / "one"
    sfrj(env, "campaign", "run", *BASE, "--chunk", str(N), "--out", str(out))
    assert len(list((out / "cases").iterdir())) == 1
    return out


def test_dmac_paper_bit_identical_across_chunk_sizes(ref, one_chunk):
    """docs/contracts.md §4: results independent of the chunk size, bit for bit. XLA-CPU rounds 1- and
    2-case batches differently (1e-13 N); the engine pads those to 4 cases (loop.MIN_SHARD),
    and from 3 cases up a case's arithmetic is bitwise independent of its batch."""
    assert_same_results(ref, one_chunk)


def test_dmac_paper_across_chunk_sizes_agrees_to_round_off(ref, one_chunk):
    """What holds today: the same cases and statuses, every number to round-off (the largest
    differences seen are ~1e-11 relative in z and Theta after 40 steps)."""
    a, b = load(ref), load(one_chunk)
    assert b.cases["case_id"].tolist() == list(range(N))
    for col in ("case_id", "seed", "status", "converged", "feasible", "alpha", "eta_c",
                "altitude_m", "settle_step"):
        pd.testing.assert_series_equal(a.cases[col], b.cases[col], check_exact=True)
    ha, hb = a.histories(), b.histories()
    assert ha.columns.tolist() == hb.columns.tolist()
    for col in ha.columns:
        x, y = ha[col].to_numpy(), hb[col].to_numpy()
        if x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=1e-8, atol=1e-10 * np.nanmax(np.abs(x)),
                                       err_msg=col)
        else:
            np.testing.assert_array_equal(y, x, err_msg=col)


# --- a worker process killed mid-chunk ---------------------------------------------------------
def test_joblib_worker_sigkilled_mid_chunk_is_rerun(ref, env, tmp_path):
    """loky reports the dead worker (TerminatedWorkerError); the runner reruns the unwritten
    chunks on a fresh pool: exit 0, every case once, bitwise the uninterrupted run."""
    out, marker = tmp_path / "joblib", tmp_path / "killed-once"
    p = run(env, out, "--backend", "joblib", "--jobs", "2",
            extra_env={KILL: f"2:{marker}"})
    assert marker.exists()                        # the hook fired: a worker died in chunk 2
    assert "worker process died (TerminatedWorkerError)" in p.stderr, p.stderr
    assert_same_results(ref, out)
    m = json.loads((out / "manifest.json").read_text())
    assert m["complete"] and m["chunks_done"] == [0, 1, 2, 3]
    assert [r["backend"] for r in m["runs"]] == ["joblib"] and m["runs"][0]["finished"]
    assert_no_debris(out)


def test_dask_worker_sigkilled_mid_chunk_is_rescheduled(ref, env, tmp_path):
    """The nanny restarts the dead worker and the scheduler reruns its task: exit 0, every
    case once, bitwise the uninterrupted run."""
    out, marker = tmp_path / "dask", tmp_path / "killed-once"
    run(env, out, "--backend", "dask", "--jobs", "2", extra_env={KILL: f"1:{marker}"})
    assert marker.exists()
    assert_same_results(ref, out)
    assert_no_debris(out)


# --- a full disk, a file-size limit, an unwritable output ---------------------------------------
@pytest.fixture
def tmpfs(small_tmpfs):
    """A 1 MiB tmpfs (tests/conftest.py), or skip."""
    return small_tmpfs("1m")


def chunk_bytes(ref) -> int:
    return max(p.stat().st_size for p in ref.rglob("chunk-*.parquet"))


def test_full_disk_mid_campaign_then_resume(ref, env, tmpfs):
    """Room for the manifest and about one chunk: the run stops with exit 1 and one line naming
    ENOSPC and the file; nothing torn or temporary is left; after space is freed, resume
    completes the campaign bitwise equal to the uninterrupted run."""
    out = tmpfs / "camp"
    fill_disk(tmpfs, leave=3 * chunk_bytes(ref))
    p = run(env, out, rc=1)
    line = one_line(p.stderr)
    assert "No space left on device" in line and str(out) in line, line
    m = json.loads((out / "manifest.json").read_text())
    assert not m["complete"] and len(m["chunks_done"]) < 4
    assert_no_debris(out)
    (tmpfs / "filler").unlink()
    sfrj(env, "campaign", "resume", str(out), "--no-progress")
    assert_same_results(ref, out)
    assert_no_debris(out)


def test_file_size_limit_mid_campaign_leaves_no_torn_file(ref, env, tmp_path):
    """RLIMIT_FSIZE below one history chunk (works for any user): the first history write
    fails with EFBIG: exit 1, one line, no chunk file and no temporary; resume finishes it."""
    out = tmp_path / "limited"
    p = run(env, out, rc=1, fsize_limit=chunk_bytes(ref) // 2)
    line = one_line(p.stderr)
    assert "File too large" in line and "histories" in line and "chunk-00000" in line, line
    assert list((out / "cases").iterdir()) == [] and list((out / "histories").iterdir()) == []
    assert_no_debris(out)
    sfrj(env, "campaign", "resume", str(out), "--no-progress")
    assert_same_results(ref, out)


def test_output_below_a_regular_file_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "file", tmp_path / "file" / "sub"):
        assert main(["campaign", "run", *BASE, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and str(out) in err
        assert "not a directory" in err.lower() or "cannot create" in err
    assert (tmp_path / "file").read_text() == "x"


def test_read_only_filesystem(ref, tmpfs, capsys):
    """A finished campaign on read-only media still loads and summarizes; resume and a new run
    there are refused with exit 2 and one line (EROFS stops root too)."""
    shutil.copytree(ref, tmpfs / "camp")
    subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
    with pytest.raises(OSError):
        (tmpfs / "probe").write_text("x")
    assert main(["results", "summary", str(tmpfs / "camp"), "--json"]) == 0
    assert last_json(capsys.readouterr().out)["cases"] == N
    for argv in (["campaign", "resume", str(tmpfs / "camp"), "--no-progress"],
                 ["campaign", "run", *BASE, "--out", str(tmpfs / "new")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Read-only file system" in err, err


def test_unwritable_directory_for_a_normal_user(env):
    """chmod 0o555 stops a normal user. Root writes through it, so a root test process runs the
    command as an unprivileged user (``setpriv``, tests/conftest.py): exit 2, one line naming
    the folder and EACCES, nothing written. The same user lists the campaigns (exit 0), so the
    refusal is the folder's permission, not a user who cannot run the package."""
    base = Path(tempfile.mkdtemp(prefix="sfrj-perm-"))
    try:
        base.chmod(0o755)                        # traversable by the child's user
        home = base / "home"
        home.mkdir()
        home.chmod(0o777)                        # its caches and HOME
        child = {**env, "HOME": str(home), "SFRJ_CACHE_DIR": str(home / "sfrj"),
                 "JAX_COMPILATION_CACHE_DIR": str(home / "jax"), "MPLCONFIGDIR": str(home)}
        sfrj(child, "campaign", "list", as_nobody=True)
        d = base / "ro"
        d.mkdir()
        d.chmod(0o555)
        p = sfrj(child, "campaign", "run", *BASE, "--out", str(d / "camp"), rc=2,
                 as_nobody=True)
        line = one_line(p.stderr)
        assert "Permission denied" in line and str(d / "camp") in line, line
        assert list(d.iterdir()) == []
    finally:
        shutil.rmtree(base, ignore_errors=True)


# --- damaged chunk files -------------------------------------------------------------------------
def flip_bit_in_data(path) -> None:
    """Flip one bit in the middle of the column data (inside a data page, past the header)."""
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x10
    path.write_bytes(bytes(data))


def test_damaged_chunks_are_detected_and_rerun(ref, env, tmp_path, capsys):
    out = tmp_path / "damaged"
    shutil.copytree(ref, out)
    st = Store(out)
    # 1. a flipped bit inside a history page: the footer and case ids still read, the page CRC
    #    does not match -> reads refuse it (not silently different numbers)
    flip_bit_in_data(st.chunk_path("histories", 1))
    c = load(out)
    assert c.complete and len(c.cases) == N
    with pytest.raises(ValueError, match="chunk-00001.*unreadable histories.*resume"):
        c.histories()
    assert "unreadable" in st.check_chunk(c.spec, 1, verify=True)
    # 2. a missing history file, a truncated case file, a stray temporary of a killed writer
    st.chunk_path("histories", 2).unlink()
    cf = st.chunk_path("cases", 3)
    cf.write_bytes(cf.read_bytes()[:200])
    (out / "cases" / ".tmp-chunk-00000.parquet.abc").write_bytes(b"half")
    assert main(["results", "summary", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "resume" in err
    p = sfrj(env, "campaign", "resume", str(out), "--no-progress")
    for i in (1, 2, 3):
        assert f"chunk {i:05d}" in p.stderr
    assert "chunk 00000" not in p.stderr              # the sound chunk is kept, not rerun
    assert_same_results(ref, out)
    assert_no_debris(out)


def test_damaged_manifest_is_refused(ref, tmp_path, capsys):
    out = tmp_path / "manifest"
    shutil.copytree(ref, out)
    (out / "manifest.json").write_text('{"spec": {"name": ')
    for argv in (["campaign", "resume", str(out), "--no-progress"],
                 ["results", "summary", str(out)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "unreadable manifest" in err
    assert np.array_equal(sorted(p.name for p in (out / "cases").iterdir()),
                          sorted(p.name for p in (ref / "cases").iterdir()))
