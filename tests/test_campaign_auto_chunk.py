"""``chunk = "auto"`` (the default): the chunk size comes from the case count and the memory
available (campaigns.core.memory), is fixed when the campaign is created, and is kept by continued
runs. A run whose output cannot fit on the disk is refused before anything is written."""

import json

import pytest
from conftest import last_json, sfrj

from campaigns import specs as specmod
from campaigns.core import memory
from campaigns.core.errors import BadInput
from campaigns.execution import runner


def test_auto_chunk_resolved_from_memory_and_kept(tmp_path):
    spec = specmod.resolve({"name": "t", "cases": 3, "steps": 20, "histories": "none",
                            "commands": {"rule": "fixed", "values_N": [100.0]},
                            "convergence": {"window": 5}}, {})
    assert spec["chunk"] == "auto"
    fixed = runner.resolve_chunk(spec, tmp_path / "new")
    assert fixed["chunk"] == 3               # a campaign that fits one chunk runs as one chunk
    out = tmp_path / "c"
    runner.run_spec(spec, out, progress=False)
    stored = json.loads((out / "manifest.json").read_text())["spec"]["chunk"]
    assert stored == fixed["chunk"]
    # an existing campaign keeps the chunk it was created with, whatever memory says now
    m = json.loads((out / "manifest.json").read_text())
    m["spec"]["chunk"] = 7
    (out / "manifest.json").write_text(json.dumps(m))
    assert runner.resolve_chunk(spec, out)["chunk"] == 7


def test_memory_budget_bounds_the_chunk():
    """With histories a case needs more memory, so the chunk is smaller; a tiny budget gives 1."""
    big = 64 << 30
    assert memory.default_chunk_size(1000, "all", available=big) <= memory.default_chunk_size(
        1000, "none", available=big)
    assert memory.default_chunk_size(1000, "all", available=1 << 30) == 1


def test_auto_chunk_follows_the_case_count():
    """The built-ins no longer pin a chunk: a plain ``--cases 1000000`` run gets chunks of
    thousands (as many as memory allows, equal sizes), a 200-case one a single chunk, and a
    process backend at least one chunk per worker."""
    big = 64 << 30
    mc = specmod.load("mc-alpha-eta", {"cases": 1_000_000, "histories": "none"})
    assert mc["chunk"] == "auto"
    most = memory.default_chunk_size(1000, "none", available=big)
    assert most == 2000
    assert memory.chunk_for(1_000_000, 1000, "none", available=big) == 2000     # 500 files
    assert memory.chunk_for(100_001, 1000, "none", available=big) == 1961        # 51 equal
    assert memory.chunk_for(200, 1000, "all", available=big) == 200              # one chunk
    assert memory.chunk_for(200, 1000, "all", jobs=2, available=big) == 100      # one per worker
    assert memory.chunk_for(1, 1000, "all", jobs=4, available=big) == 1
    # memory still bounds it: less memory, more (smaller) chunks
    assert memory.chunk_for(1_000_000, 1000, "all", available=8 << 30) < 2000
    spec = runner.resolve_chunk(specmod.load("mc-alpha-eta"), "/nonexistent/x")
    assert spec["chunk"] == memory.chunk_for(200, 1000, "all")
    assert specmod.n_chunks(spec) == -(-200 // spec["chunk"])


def _tiny(tmp_path, **over):
    return specmod.resolve({"name": "t", "cases": 4, "steps": 20, "chunk": 4,
                            "commands": {"rule": "fixed", "values_N": [100.0]},
                            "convergence": {"window": 5}, **over}, {})


def test_output_estimate_refuses_a_run_that_cannot_fit(tmp_path, monkeypatch):
    """The refusal comes before anything is written: BadInput (exit 2) naming --histories when
    histories are what does not fit, else --cases; the estimate and the free space in it."""
    spec = _tiny(tmp_path)
    need = memory.output_bytes(4, 20, "all")
    lean = memory.output_bytes(4, 20, "none")
    assert need == 4 * (memory.CASE_FILE_BYTES_PER_CASE
                        + 20 * memory.HISTORY_FILE_BYTES_PER_CASE_STEP)
    monkeypatch.setattr(memory, "free_bytes", lambda path: lean + 1)
    out = tmp_path / "refused"
    with pytest.raises(BadInput, match=r"invalid histories='all': allowed 'none'.*free") as e:
        runner.run_spec(spec, out, progress=False)
    assert e.value.field == "histories"
    assert not out.exists()                                # nothing written, not even the lock
    monkeypatch.setattr(memory, "free_bytes", lambda path: lean - 1)
    with pytest.raises(BadInput, match=r"invalid cases=4: allowed at most about 3 more cases"):
        runner.run_spec(_tiny(tmp_path, histories="none"), out, progress=False)
    assert not out.exists()
    monkeypatch.setattr(memory, "free_bytes", lambda path: need)     # fits exactly: runs
    runner.run_spec(spec, out, progress=False)
    assert (out / "manifest.json").exists()


def test_refusal_on_a_small_disk_from_the_cli(env, small_tmpfs):
    """The plain command on a 1 MB disk: exit 2, one line with the estimate, the free space and
    the flag that changes it; with --histories none it fits and runs."""
    mnt = small_tmpfs("1m")
    args = ["campaign", "run", "mc-alpha-eta", "--cases", "300", "--set", "steps=60",
            "--no-progress", "--out", str(mnt / "mc")]
    p = sfrj(env, *args, rc=2)
    line = p.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert "invalid histories='all'" in line and "--histories none" in line
    assert "MB to" in line and "free" in line
    assert not (mnt / "mc").exists()
    p = sfrj(env, *args, "--histories", "none", "--json")
    assert last_json(p.stdout)["cases"] == 300


def test_estimate_is_printed_with_progress(tmp_path, capsys):
    runner.run_spec(_tiny(tmp_path, histories="none"), tmp_path / "p", progress=True)
    err = capsys.readouterr().err
    assert "t: 4 cases in chunks of 4, about 2.4 kB of Parquet into" in err and "free)" in err
