"""The fast gain of the loop (warm Hewer + certificate + SDA-30 fallback, docs/controller.md §11) against its
slow twin (SDA-30 with the acceptance test at every step, ``gain='sda'``), and the loop's
peer-independence (issue "Performance"; style.md habit 6).

* mc-alpha-eta at full size (200 cases x 1000 steps, controller ``dmac``): accept/reject agree on
  >= 99.9 % of the case-steps (observed: 100 %) and the gains accepted by both agree to 1e-6
  relative (observed ~1e-9: Newton stopped at a step < 1e-6, its error ~ step^2, against SDA-30
  at round-off).
* A case's results do not depend on the other cases of its batch: the same case at another
  position, or in a batch of another size (>= 3), gives bit-identical histories (the campaign
  tests compare chunkings bitwise). The batch-level stages (compacted extra Hewer steps and SDA
  fallback) run every case's own arithmetic, whichever peers share the compacted chunk.
"""

import jax
import numpy as np
import pytest

from campaigns.execution.engine import builtin_inputs
from sfrj import loop


def _run(cases, table, n_steps, **ctrl):
    base = ctrl.pop("preset", "dmac")
    cfg = loop.LoopConfig(n_steps=n_steps, controller=loop.replace(loop.PRESETS[base], **ctrl))
    return jax.tree_util.tree_map(np.asarray, loop.simulate(cases, cfg, table))


@pytest.mark.slow
def test_fast_gain_matches_sda30_on_mc_alpha_eta(table):
    spec, _, cases = builtin_inputs(200, 1000)
    fast, _ = _run(cases, table, 1000)
    ref, _ = _run(cases, table, 1000, gain="sda")
    agree = np.mean(fast.gain_accepted == ref.gain_accepted)
    assert agree >= 0.999, agree
    both = fast.gain_accepted & ref.gain_accepted
    assert both.mean() > 0.9  # the comparison covers most steps
    nK = np.linalg.norm(ref.K, axis=-1)
    rel = np.linalg.norm(fast.K - ref.K, axis=-1) / np.maximum(nK, 1e-300)
    assert np.all(rel[both] < 1e-6), rel[both].max()
    # the closed loop follows: thrust agrees far inside the 1 % convergence band
    np.testing.assert_allclose(fast.thrust, ref.thrust, rtol=1e-6)


@pytest.mark.parametrize("preset", ["dmac", "dmac-paper"])
def test_case_results_do_not_depend_on_peers(table, preset):
    n_steps = 60
    _, _, cases = builtin_inputs(12, n_steps)
    big, big_s = _run(cases, table, n_steps, preset=preset)
    assert big.gain_accepted.any()
    take = lambda idx: jax.tree_util.tree_map(lambda a: a[np.asarray(idx)], cases)  # noqa: E731
    # other peers at the same shape (the big batch reversed: its program, no compile) and at
    # two other shapes (3 and 7 cases, one device each). Each shape is a program of its own,
    # ~10-20 s to compile, so a third one (4 cases, also one device) was dropped for its cost
    for idx in (list(range(11, -1, -1)), [11, 5, 0], [5, 2, 8, 4, 6, 10, 0]):
        small, small_s = _run(take(idx), table, n_steps, preset=preset)
        for j, i in enumerate(idx):
            for name, a, b in zip(loop.StepOut._fields, big, small, strict=True):
                if a is None:  # an output of an effect that is off (loop.StepOut)
                    assert b is None, name
                    continue
                np.testing.assert_array_equal(a[i], b[j], err_msg=f"{name}, case {i} in {idx}")
            for a, b in zip(big_s, small_s, strict=True):
                np.testing.assert_array_equal(a[i], b[j])
    # Batches of 1 or 2 cases are compiled differently by XLA on CPU (the plant alone, preset
    # 'pi', shows it too, and so did the loop before the fast gain): they agree at round-off
    # only. Campaign chunks are padded to the chunk size, so this concerns chunk sizes < 3.
    for idx in ([5], [3, 7]):
        small, _ = _run(take(idx), table, n_steps, preset=preset)
        for j, i in enumerate(idx):
            np.testing.assert_allclose(small.thrust[j], big.thrust[i], rtol=1e-12)


def test_split_over_devices_is_bitwise_one_device(table):
    """``simulate`` splits a batch over the devices (one per core on CPU, sfrj/__init__.py);
    the split is a performance choice only: every output equals the one-device run bitwise.
    (The 12 cases x 60 steps of test_case_results_do_not_depend_on_peers[dmac]: the split
    program is that test's, only the one-device one is compiled here.)"""
    if jax.device_count() < 2:
        pytest.skip("one device only (SFRJ_CPU_DEVICES=1 or a single-core machine)")
    n_steps = 60
    _, _, cases = builtin_inputs(12, n_steps)
    cfg = loop.LoopConfig(n_steps=n_steps)
    assert loop.shard_count(12) >= 2
    split = loop.simulate(cases, cfg, table)
    one = jax.jit(loop._simulate, static_argnames="cfg")(cases, cfg, table)
    for a, b in zip(jax.tree_util.tree_leaves(split), jax.tree_util.tree_leaves(one),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    d = jax.device_count()
    assert loop.preferred_batch(loop.MIN_SHARD * d + 1) % d == 0  # padded to use every device
    assert loop.preferred_batch(1) == loop.MIN_SHARD


def test_cpu_device_count_from_the_environment():
    """``SFRJ_CPU_DEVICES``: 1 turns the split off; a bad value is refused with a warning naming
    the variable and its range, and the core count is used (real interpreter processes)."""
    import os
    import subprocess
    import sys

    def devices(value):
        env = dict(os.environ, SFRJ_CPU_DEVICES=value)
        env.pop("XLA_FLAGS", None)
        p = subprocess.run([sys.executable, "-c", "import sfrj, jax; print(jax.device_count())"],
                           env=env, capture_output=True, text=True, check=True, timeout=120)
        return int(p.stdout.strip()), p.stderr

    assert devices("1") == (1, "")
    n, err = devices("two")
    assert n == min(len(os.sched_getaffinity(0)), 64)
    assert "SFRJ_CPU_DEVICES='two' ignored: allowed an integer in [1, 64]" in err
