"""A campaign's per-case inputs (docs/architecture.md §1): laws and streams, the one
quantile/copula map with reliability's standard space, the study designs' draws, and the case
table.
"""

from __future__ import annotations

from . import cases, designs, laws, standard
from .cases import (
    CHECK_BLOCK,
    check_draws,
    draw_param,
    reachable_commands,
    sample_cases,
)
from .designs import (
    DESIGN_STREAM,
    REPLICATE_COLUMN,
    SALTELLI_STREAM,
    correlated_random,
    design_matrix,
    design_values,
    explicit_table,
    replicate_interval,
    replicate_of,
    unit_design,
)
from .laws import (
    STREAMS,
    case_rng,
    constant_value,
    direct_draw,
)
from .standard import (
    StandardSpace,
    cholesky,
    correlate,
    from_normal,
    from_unit,
    quantile,
    standard_space,
)

__all__ = [
    "CHECK_BLOCK",
    "DESIGN_STREAM",
    "REPLICATE_COLUMN",
    "SALTELLI_STREAM",
    "STREAMS",
    "StandardSpace",
    "case_rng",
    "cases",
    "check_draws",
    "cholesky",
    "constant_value",
    "correlate",
    "correlated_random",
    "design_matrix",
    "design_values",
    "designs",
    "direct_draw",
    "draw_param",
    "explicit_table",
    "from_normal",
    "from_unit",
    "laws",
    "quantile",
    "reachable_commands",
    "replicate_interval",
    "replicate_of",
    "sample_cases",
    "standard",
    "standard_space",
    "unit_design",
]
