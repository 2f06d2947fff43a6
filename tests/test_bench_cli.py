"""``sfrj bench``: the benchmark command runs end to end at a tiny size and reports every kernel.

Timings are never asserted (shared, noisy machines): only that each kernel ran, the keys of the
JSON contract (docs/contracts.md §6) and the bad-input rule.
"""

from __future__ import annotations

import json

from campaigns.cli import main


def test_bench_tiny_reports_every_kernel(capsys):
    rc = main(["bench", "--json", "--cases", "8", "--steps", "12", "--repeats", "1",
               "--ref-cases", "1", "--ref-steps", "4", "--no-sda"])
    assert rc == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("batch_case_steps_per_s", "reference_case_steps_per_s", "speedup", "compile_s",
                "floor_case_steps_per_s", "batch_s", "floor_s", "one_device_s", "devices",
                "effects_s", "effects_vs_batch"):
        assert key in r and r[key] is not None, key
    assert set(r["kernels"]) == {"batch", "floor", "one_device", "effects"}
    assert r["kernels"]["floor"].get("accepted_fraction") is None  # the floor computes no gain
    assert 0.0 < r["kernels"]["batch"]["accepted_fraction"] <= 1.0
    # the end-to-end figures: fresh processes, cold (empty cache) and warm campaign at this shape
    for key in ("cli_start_s", "campaign_list_s", "numpy_import_s", "campaign_cold_s",
                "campaign_warm_s", "campaign_warm_vs_batch", "cli_start_vs_numpy"):
        assert isinstance(r[key], float) and r[key] > 0, key
    assert len(r["end_to_end_runs"]["campaign_warm_s"]) == 1
    # the reference loop (direct Cantera) and the batch agree on the same cases
    assert r["reference"]["max_rel_thrust_vs_batch_cantera"] < 1e-6


def test_bench_bad_input_exits_2(capsys):
    assert main(["bench", "--cases", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cases" in err[0]


def test_bench_no_e2e_skips_them(capsys, monkeypatch):
    from campaigns.cli import bench

    monkeypatch.setattr(bench, "end_to_end", lambda *a, **k: (_ for _ in ()).throw(
        AssertionError("ran the end-to-end figures")))
    # the sizes of test_bench_tiny_reports_every_kernel: its programs are reused (in this
    # process's caches), so this test pays no compilation of its own
    rc = main(["bench", "--json", "--cases", "8", "--steps", "12", "--repeats", "1",
               "--ref-cases", "1", "--ref-steps", "4", "--no-sda", "--no-e2e"])
    assert rc == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "campaign_warm_s" not in r
