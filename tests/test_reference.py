"""The batched loop against its slow twin, :func:`sfrj.reference.simulate_reference` (case by
case, NumPy RLS, SciPy DARE gains with an eigenvalue stability test), on the same plant.

Both use the shipped table, so the difference is the controller code alone: RLS recursion,
SDA / warm Hewer vs SciPy's DARE, acceptance test, law, integrator, anti-windup and port growth.
Tolerances: the two gain solvers agree to ~1e-12 per step (tests/test_control.py); over 80 steps
the closed loop carries that into thrust at ~1e-10 relative, so 1e-8 leaves two decades.
"""

import numpy as np
import pytest

from sfrj import loop
from sfrj.reference import simulate_reference

STEPS = 80


@pytest.mark.parametrize("preset", ["dmac", "pi", "dmac-paper", "pi-table"])
def test_batched_loop_equals_the_reference_loop(table, cases, preset):
    cfg = loop.LoopConfig(n_steps=STEPS).with_controller(preset)
    fast, _ = loop.simulate(cases, cfg, table)
    ref = simulate_reference(cases, cfg, table)
    np.testing.assert_allclose(np.asarray(fast.thrust), ref.thrust, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(fast.u), ref.u, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(fast.gain_accepted), ref.gain_accepted)
    np.testing.assert_allclose(np.asarray(fast.K), ref.K, rtol=1e-7, atol=1e-9)
    assert ref.elapsed_s > 0


def test_reference_refuses_an_unknown_controller(table, cases):
    from dataclasses import dataclass
    from typing import ClassVar

    from sfrj.control.base import ControllerConfig

    @dataclass(frozen=True)
    class Other(ControllerConfig):
        kind: ClassVar[str] = "other"

    with pytest.raises(ValueError, match="knows 'dmac' and 'pi'"):
        simulate_reference(cases, loop.LoopConfig(n_steps=2, controller=Other()), table)
