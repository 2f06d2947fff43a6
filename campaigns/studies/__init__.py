"""Studies on top of campaigns (docs/architecture.md §1): tuning (``sfrj tune``), the
adaptation study, its mechanisms, reliability (``sfrj reliability``) and the paper's tables;
each a module of its own, their entry points re-exported here.
"""

from __future__ import annotations

from . import adaptation, mechanisms, paper, reliability, tuner
from .adaptation import (
    run_study,
)
from .mechanisms import (
    run_mechanisms,
)
from .reliability import (
    run_reliability,
)
from .tuner import (
    tune,
)

__all__ = [
    "adaptation",
    "mechanisms",
    "paper",
    "reliability",
    "run_mechanisms",
    "run_reliability",
    "run_study",
    "tune",
    "tuner",
]
