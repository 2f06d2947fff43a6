"""Reliability of the table path: injected Cantera failures through ``sfrj table build``, a table
file that cannot be written, and damaged table files met by every command that reads one.

tests/test_surrogate.py covers ``build_table`` with an injected point function (retry recorded,
raise, fill) and ``load_table`` refusing a flipped, re-digested or wrong-schema file. Here the same
faults go through the command line: the documented hook ``SFRJ_FAULT_EQUILIBRIUM`` (surrogate/
build.py) makes Cantera's solvers fail at chosen nodes inside the real build (Cantera runs
everywhere else, in loky workers when ``--jobs 2``). A full disk is a real one where this machine
allows it: a tiny tmpfs (root with mount rights), else the test is skipped; a read-only place is
a path below a regular file, which stops root too.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import fill_disk, last_json, main_rc, sfrj

import surrogate
from campaigns.cli import main
from surrogate.certificate import tolerance_of, violations
from surrogate.table import default_table, load_table

TINY = ["--phi-min", "0.8", "--phi-max", "1.2", "--n-phi", "3", "--n-t2", "2", "--n-p4", "2",
        "--certify-points", "8", "--no-progress", "--json"]
HOOK = "SFRJ_FAULT_EQUILIBRIUM"


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """The tiny grid built without faults (one process)."""
    path = tmp_path_factory.mktemp("clean") / "clean.npz"
    assert main(["table", "build", "--out", str(path), "--jobs", "1", *TINY]) == 0
    return load_table(path)


def test_cli_build_retries_injected_failures_and_records_them(tmp_path, clean, monkeypatch,
                                                              capsys):
    """'auto' fails at two nodes: 'gibbs' takes over, the build completes, the file records
    both nodes and their solver, and the values are Cantera's. (One process: the loky path of
    the same retry is tests/test_surrogate.py's.)"""
    capsys.readouterr()
    monkeypatch.setenv(HOOK, "auto@0,0,0;2,1,1")
    out = tmp_path / "retried.npz"
    assert main(["table", "build", "--out", str(out), "--jobs", "1", *TINY]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["retried"] == 2 and s["failed"] == 0
    t = load_table(out)
    # the certificate (8 held-out points against Cantera) of the retried build: its verdict is
    # the one its own errors give, and the clean build's (the same values, to 1e-7)
    assert s["certificate"]["points"] == 8 and s["certificate"] == t.provenance["certificate"]
    passes = not violations(s["certificate"], tolerance_of(t))
    assert s["certificate_passes"] is passes is clean.provenance["certificate_passes"]
    f = t.provenance["failures"]
    phi, T, p = t.spec.nodes()
    assert sorted(tuple(r[:3]) for r in f["retried"]) == sorted(
        [(phi[0], T[0], p[0]), (phi[2], T[1], p[1])])
    assert {r[3] for r in f["retried"]} == {"gibbs"}
    np.testing.assert_allclose(np.asarray(t.values), np.asarray(clean.values), rtol=1e-7)
    with np.load(out) as z:
        assert z["retried_coords"].shape == (2, 3)


def test_cli_build_every_solver_failing_stops_cleanly_or_fills(tmp_path, clean, monkeypatch,
                                                               capsys):
    capsys.readouterr()
    monkeypatch.setenv(HOOK, "all@2,1,1")
    out = tmp_path / "failed.npz"
    assert main(["table", "build", "--out", str(out), "--jobs", "1", *TINY]) == 1
    io = capsys.readouterr()
    line = _one_line(io.err)
    assert line.startswith("sfrj: table build failed:") and "every solver" in line
    assert "1 of 20 nodes" in line and "--on-failure fill" in line
    assert not out.exists() and os.listdir(tmp_path) == []       # nothing, not even a temporary
    # the same with the fill rule: built, the node recorded as filled
    assert main(["table", "build", "--out", str(out), "--jobs", "1", "--on-failure", "fill",
                 *TINY]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["failed"] == 1 and s["retried"] == 0
    t = load_table(out)
    assert len(t.provenance["failures"]["filled"]) == 1
    v, r = t.grid_values(), clean.grid_values()
    assert np.all(np.isfinite(v)) and abs(v[2, 1, 1, 0] / r[2, 1, 1, 0] - 1) < 0.05


def test_cli_build_bad_hook_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(HOOK, "auto@99,0,0")
    with pytest.raises(ValueError, match=HOOK):
        main(["table", "build", "--out", str(tmp_path / "x.npz"), "--jobs", "1", *TINY])


def test_cli_build_unwritable_out_is_refused_before_building(tmp_path, capsys):
    (tmp_path / "file").write_text("not a directory")
    for out, why in ((tmp_path / "file" / "t.npz", "writable"), (tmp_path, "directory")):
        assert main(["table", "build", "--out", str(out), "--jobs", "1", *TINY]) == 2
        line = _one_line(capsys.readouterr().err)
        assert "--out" in line and why in line
    assert sorted(os.listdir(tmp_path)) == ["file"]


@pytest.fixture
def tiny_fs(small_tmpfs):
    """A 256 KiB tmpfs (tests/conftest.py), or skip."""
    return small_tmpfs("256k")


def test_table_save_on_a_full_disk_leaves_no_file(tmp_path, clean, tiny_fs, capsys):
    """The table file on a full disk: ENOSPC; through the CLI exit 1, one line naming it, no
    partial table and no temporary; an older table at that path stays intact."""
    fill_disk(tiny_fs)
    with pytest.raises(OSError) as exc:
        clean.save(tiny_fs / "t.npz")
    assert exc.value.errno == 28
    assert sorted(os.listdir(tiny_fs)) == ["filler"]
    # through the CLI, over an existing good table
    (tiny_fs / "filler").unlink()
    good = clean.save(tiny_fs / "t.npz").read_bytes()
    fill_disk(tiny_fs)
    capsys.readouterr()
    assert main(["table", "build", "--out", str(tiny_fs / "t.npz"), "--jobs", "1", *TINY]) == 1
    line = _one_line(capsys.readouterr().err)
    assert "No space left on device" in line
    assert sorted(os.listdir(tiny_fs)) == ["filler", "t.npz"]
    assert (tiny_fs / "t.npz").read_bytes() == good


def test_table_build_past_a_file_size_limit_keeps_the_old_table(tmp_path, clean, env):
    """The full-disk path where no tmpfs can be mounted: a per-process file-size limit
    (``RLIMIT_FSIZE``, which stops root too; the write fails with EFBIG) below the table's size,
    over an existing good table: exit 1, one line naming the error, the old table intact and no
    temporary."""
    good = clean.save(tmp_path / "t.npz").read_bytes()
    limit = len(good) // 2
    p = sfrj(env, "table", "build", "--out", str(tmp_path / "t.npz"), "--jobs", "1", *TINY,
             rc=1, fsize_limit=limit, extra_env={"JAX_ENABLE_COMPILATION_CACHE": "false"})
    line = _one_line(p.stderr)
    assert "File too large" in line and str(tmp_path / "t.npz") in line, line
    assert sorted(os.listdir(tmp_path)) == ["t.npz"]
    assert (tmp_path / "t.npz").read_bytes() == good


# --- damaged table files, met by the commands that read them ----------------------------------
def _damaged(tmp_path) -> dict:
    src = surrogate.table.default_table_path().read_bytes()
    flipped = bytearray(src)
    flipped[len(src) // 2] ^= 0x40
    files = {"truncated": src[: len(src) // 3], "flipped": bytes(flipped), "empty": b"",
             "not-npz": b"PK\x03\x04 hello"}
    out = {}
    for name, data in files.items():
        out[name] = tmp_path / f"{name}.npz"
        out[name].write_bytes(data)
    return out


def test_table_commands_refuse_a_damaged_file(tmp_path, capsys):
    for name, path in _damaged(tmp_path).items():
        for cmd in ("info", "check"):
            extra = ["--points", "5"] if cmd == "check" else []
            assert main_rc(["table", cmd, "--table", str(path), *extra]) == 2, (name, cmd)
            line = _one_line(capsys.readouterr().err)
            assert "invalid table=" in line and ("corrupted" in line or "checksum" in line
                                                 or "lacks" in line), (name, line)


@pytest.fixture
def damaged_shipped_table(tmp_path, monkeypatch):
    """The shipped table path pointed at a bit-flipped copy (the cached table dropped), for the
    commands that load it implicitly; restored afterwards."""
    bad = _damaged(tmp_path)["flipped"]
    monkeypatch.setattr(surrogate.table, "default_table_path", lambda: bad)
    default_table.cache_clear()
    yield bad
    monkeypatch.undo()
    default_table.cache_clear()


def test_plant_and_campaign_refuse_a_damaged_shipped_table(tmp_path, damaged_shipped_table,
                                                           capsys):
    assert main(["plant", "--json"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "corrupted" in line or "checksum" in line
    out = tmp_path / "camp"
    assert main(["campaign", "run", "step", "--set", "steps=20", "--set", "convergence.window=5",
                 "--out", str(out), "--no-progress"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "invalid table=" in line and "sfrj table build" in line
    assert not out.exists()                  # refused before the store was touched
    # sfrj campaign validate makes the same check (nothing simulated)
    assert main(["campaign", "validate", "step", "--out", str(out)]) == 2
    assert "invalid table=" in _one_line(capsys.readouterr().err)
    # the cantera equilibrium needs no table: not refused for the table's sake
    from campaigns import specs as S
    from campaigns.execution.runner import check_table

    check_table(S.load("step", {"equilibrium": "cantera"}))
