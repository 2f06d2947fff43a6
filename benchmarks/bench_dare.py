"""Benchmark: batched DMAC DARE kernels vs the host references (docs/controller.md §6.4).

For a batch of DMAC-shaped systems (A 3x3, B 3x1, C = [0 0 1], Q = I_4, R = 1), times after
compilation: SDA-30 via ``vmap``, the full ``dmac_gain`` (augment + SDA-30 + gain + checks),
``scipy.linalg.solve_discrete_are`` looped, ``control.dlqr`` looped, and the warm-started
``hewer_gain`` fast path. Median of 5 runs. Prints a table and one JSON line.

The host loops are sensitive to BLAS threading: on a loaded 2-core VM, multithreaded OpenBLAS
made each 4x4 scipy DARE ~7x slower than ``OPENBLAS_NUM_THREADS=1``; the JSON records the
setting.

Usage: ``python benchmarks/bench_dare.py [--batch 200] [--runs 5] [--seed 0]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import control
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla

import sfrj  # noqa: F401  (float64)
from sfrj.control import dmac_gain, hewer_gain, lqi_augment, sda_dare

C = np.array([[0.0, 0.0, 1.0]])
Q4 = np.eye(4)
R1 = np.eye(1)


def make_systems(batch: int, seed: int):
    """DMAC-shaped random systems: A with spectral radius in [0, 1.2], random B."""
    rng = np.random.default_rng(seed)
    As = rng.standard_normal((batch, 3, 3))
    rho = np.max(np.abs(np.linalg.eigvals(As)), axis=1)
    As *= (rng.uniform(0.0, 1.2, batch) / rho)[:, None, None]
    Bs = rng.standard_normal((batch, 3, 1))
    return As, Bs


def _median_time(fn, runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=200)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    As, Bs = make_systems(args.batch, args.seed)
    Theta = jnp.asarray(np.concatenate([As, Bs], axis=2))
    K_prev = jnp.zeros((args.batch, 1, 4))
    Aa_np = np.stack([np.block([[A, np.zeros((3, 1))], [-C, np.ones((1, 1))]]) for A in As])
    Ba_np = np.concatenate([Bs, np.zeros((args.batch, 1, 1))], axis=1)
    Aa, Ba = jnp.asarray(Aa_np), jnp.asarray(Ba_np)

    sda = jax.jit(jax.vmap(lambda a, b: sda_dare(a, b, Q4, R1, iters=30)))
    gain = jax.jit(jax.vmap(lambda th, kp: dmac_gain(th, C, Q4, R1, kp)))
    # Sanity: the kernels agree with the augmentation used here.
    assert np.allclose(np.asarray(jax.vmap(lambda a, b: lqi_augment(a, b, C))(As, Bs)[0]), Aa_np)

    t0 = time.perf_counter()
    jax.block_until_ready(sda(Aa, Ba))
    compile_sda = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(gain(Theta, K_prev))
    compile_gain = time.perf_counter() - t0

    # Fast path (docs/controller.md §11), warm-started from the SDA gains as inside the loop: the
    # certified Hewer path, no fallback.
    ref = gain(Theta, K_prev)
    hewer = jax.jit(lambda th, kp, gp: hewer_gain(th, C, Q4, R1, kp, gp)[0])
    warm = hewer(Theta, ref.K, ref.dc_gain)
    jax.block_until_ready(warm)
    assert np.array_equal(np.asarray(warm.accepted), np.asarray(ref.accepted))

    def run_scipy():
        for a, b in zip(Aa_np, Ba_np, strict=True):
            X = sla.solve_discrete_are(a, b, Q4, R1)
            np.linalg.solve(R1 + b.T @ X @ b, b.T @ X @ a)

    def run_dlqr():
        for A, B in zip(As, Bs, strict=True):
            control.dlqr(A, B, Q4, R1, integral_action=-C)

    rows = {
        "sda30_vmap": _median_time(lambda: jax.block_until_ready(sda(Aa, Ba)), args.runs),
        "dmac_gain_vmap": _median_time(
            lambda: jax.block_until_ready(gain(Theta, K_prev)), args.runs
        ),
        "hewer_gain_warm": _median_time(
            lambda: jax.block_until_ready(hewer(Theta, ref.K, ref.dc_gain)), args.runs
        ),
        "scipy_solve_discrete_are_loop": _median_time(run_scipy, args.runs),
        "control_dlqr_loop": _median_time(run_dlqr, args.runs),
    }
    accepted = int(np.sum(np.asarray(gain(Theta, K_prev).accepted)))

    print(f"DMAC DARE benchmark: batch {args.batch}, median of {args.runs} runs, after JIT")
    print(f"{'kernel':34s} {'ms/batch':>10s} {'us/system':>10s}")
    for name, t in rows.items():
        print(f"{name:34s} {1e3 * t:10.2f} {1e6 * t / args.batch:10.1f}")
    print(
        f"compile: SDA {compile_sda:.2f} s, dmac_gain {compile_gain:.2f} s; "
        f"accepted {accepted}/{args.batch}"
    )
    result = {
        "batch": args.batch,
        "runs": args.runs,
        "ms_per_batch": {k: round(1e3 * v, 3) for k, v in rows.items()},
        "compile_s": {"sda30": round(compile_sda, 3), "dmac_gain": round(compile_gain, 3)},
        "accepted": accepted,
        "backend": jax.default_backend(),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
