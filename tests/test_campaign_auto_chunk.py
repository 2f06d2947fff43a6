"""``chunk = "auto"`` (the default): the chunk size comes from the memory available
(campaigns.memory), is fixed when the campaign is created, and is kept by continued runs."""

import json

from campaigns import memory, runner
from campaigns import spec as specmod


def test_auto_chunk_resolved_from_memory_and_kept(tmp_path):
    spec = specmod.resolve({"name": "t", "cases": 3, "steps": 20, "histories": "none",
                            "commands": {"rule": "fixed", "values_N": [100.0]},
                            "convergence": {"window": 5}}, {})
    assert spec["chunk"] == "auto"
    fixed = runner.resolve_chunk(spec, tmp_path / "new")
    assert fixed["chunk"] == memory.default_chunk_size(20, "none")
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
