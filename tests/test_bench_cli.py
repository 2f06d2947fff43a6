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
    # the reference loop (direct Cantera) and the batch agree on the same cases
    assert r["reference"]["max_rel_thrust_vs_batch_cantera"] < 1e-6


def test_bench_bad_input_exits_2(capsys):
    assert main(["bench", "--cases", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cases" in err[0]
