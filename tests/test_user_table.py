"""A table of your own (issue 21 item 7, docs/contracts.md §4.4): ``sfrj table build`` writes a
user file by default and never the shipped table unless asked; a campaign runs on it with
``--table`` (or ``table = "..."`` in a spec), records its hash, and resume refuses a changed file.

The user table is a coarse real Cantera build (16 x 11 x 9 nodes, ~1 s): coarse on purpose, so
that its interpolation differs from the shipped table's and a run on it must give other numbers
(which shows the campaign used it). The campaigns are one 60-step case (one compiled program
per table: the tables' shapes differ).
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest
from conftest import main_rc

from campaigns import api
from campaigns import specs as S
from surrogate.table import default_table_path

TINY = ["--n-phi", "16", "--n-t2", "11", "--n-p4", "9", "--jobs", "1", "--certify-points", "0",
        "--no-progress"]
RUN = ["--set", "steps=60", "--set", "convergence.window=10", "--no-progress"]


def _sha(path) -> str:
    from pathlib import Path

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """``sfrj table build`` without --out, in a fresh directory: ./table.npz, the shipped table
    untouched."""
    d = tmp_path_factory.mktemp("user-table")
    shipped = _sha(default_table_path())
    cwd = os.getcwd()
    os.chdir(d)
    try:
        assert main_rc(["table", "build", *TINY]) == 0
    finally:
        os.chdir(cwd)
    assert _sha(default_table_path()) == shipped
    return d / "table.npz"


def test_build_writes_a_user_file_by_default(built):
    assert built.is_file()


@pytest.mark.parametrize("argv, field", [
    (["--out", str(default_table_path())], "--out"),          # the shipped file, not asked for
    (["--replace-shipped", "--out", "x.npz"], "--out"),        # both: which one?
])
def test_build_never_writes_the_shipped_table_unasked(argv, field, tmp_path, capsys,
                                                      monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = _sha(default_table_path())
    rc = main_rc(["table", "build", *TINY, *argv])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and len(err.strip().splitlines()) == 1, err
    assert _sha(default_table_path()) == shipped and not (tmp_path / "x.npz").exists()


def test_campaign_runs_on_the_user_table_and_resume_refuses_a_changed_one(built, tmp_path,
                                                                            capsys):
    mine, ref = tmp_path / "mine", tmp_path / "ref"
    assert main_rc(["campaign", "run", "step", "--table", str(built), "--out", str(mine),
                    *RUN]) == 0
    assert main_rc(["campaign", "run", "step", "--out", str(ref), *RUN]) == 0
    m = json.loads((mine / "manifest.json").read_text())
    assert m["spec"]["table"] == str(built.resolve())
    assert m["table_hash"] == "file-sha256:" + _sha(built)
    r = json.loads((ref / "manifest.json").read_text())
    assert "table" not in r["spec"]                         # older specs keep their hash
    assert r["table_hash"] == "file-sha256:" + _sha(default_table_path())
    a, b = api.load(mine).histories(), api.load(ref).histories()
    # the coarse table's interpolation moves the thrust (by ~1e-4 relative): it was used
    assert not np.array_equal(a["thrust_N"].to_numpy(), b["thrust_N"].to_numpy())
    np.testing.assert_allclose(a["thrust_N"], b["thrust_N"], rtol=1e-2)
    # resume on an unchanged table is a no-op; a changed file is refused (exit 2)
    assert main_rc(["campaign", "resume", str(mine), "--no-progress"]) == 0
    capsys.readouterr()
    changed = tmp_path / "changed.npz"
    changed.write_bytes(built.read_bytes())
    os.replace(str(built), str(tmp_path / "orig.npz"))
    cwd = os.getcwd()
    os.chdir(built.parent)
    try:  # a rebuild with another certificate seed: a valid table, other bytes
        assert main_rc(["table", "build", *TINY[:-3], "--certify-points", "20", "--seed", "7",
                        "--no-progress"]) == 0
    finally:
        os.chdir(cwd)
    assert _sha(built) != _sha(changed)
    rc = main_rc(["campaign", "resume", str(mine), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "table" in err and len(err.strip().splitlines()) == 1, err
    os.replace(str(tmp_path / "orig.npz"), str(built))       # the module's table back


@pytest.mark.parametrize("argv, field", [
    (["--table", "missing.npz"], "table"),
    (["--table", "TABLE", "--equilibrium", "cantera"], "table"),
    (["--table", "DAMAGED"], "table"),
])
def test_bad_user_tables_are_refused(argv, field, built, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(built.read_bytes()[:1000])
    argv = [str(built) if a == "TABLE" else str(damaged) if a == "DAMAGED" else a for a in argv]
    rc = main_rc(["campaign", "run", "step", *argv, "--out", str(tmp_path / "o"), *RUN])
    err = capsys.readouterr().err
    assert rc == 2 and f"invalid {field}=" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_spec_table_path_is_relative_to_the_spec_file(built, tmp_path):
    spec_file = built.parent / "mine.toml"
    spec_file.write_text('name = "mine"\nsteps = 60\ntable = "table.npz"\n'
                         "[convergence]\nwindow = 10\n")
    assert S.load(str(spec_file))["table"] == str(built.resolve())
    assert "table" not in S.load("step")
