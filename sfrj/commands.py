"""Thrust command profiles: piecewise-constant segments (docs/contracts.md §4)."""

from __future__ import annotations

import numpy as np


def piecewise(commands_N, segment_steps, n_steps: int | None = None) -> np.ndarray:
    """Command [N] per step: ``commands_N[i]`` held for ``segment_steps[i]`` steps.

    If ``n_steps`` exceeds the segments' total, the last command is held to the end.
    """
    commands_N = np.asarray(commands_N, float).ravel()
    segment_steps = np.asarray(segment_steps, int).ravel()
    if commands_N.size == 0 or commands_N.size != segment_steps.size:
        raise ValueError("commands_N and segment_steps must be non-empty and of equal length")
    if np.any(segment_steps < 1):
        raise ValueError("segment_steps must be >= 1")
    prof = np.repeat(commands_N, segment_steps)
    if n_steps is not None:
        if n_steps > prof.size:
            prof = np.concatenate([prof, np.full(n_steps - prof.size, commands_N[-1])])
        prof = prof[:n_steps]
    return prof
