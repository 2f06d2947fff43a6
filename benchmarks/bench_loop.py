"""Benchmark: the closed loop on the mc-alpha-eta shape (issue "Performance", docs/contracts.md §6).

Thin wrapper of ``sfrj bench`` (campaigns/cli/bench.py): the batch (controller ``dmac``, fast
gain), its floor (``gain='none'``: plant + table + RLS, no gain), the batch on one device,
SDA-30 at every step (the gain the fast path replaces), the batch with every plant effect on,
and the reference loop (Cantera + scipy, case by case, sfrj/reference.py), median of
``--repeats`` runs after compilation, in one process. Prints a table and one JSON line.

Usage: ``python benchmarks/bench_loop.py [--cases 200] [--steps 1000] [--repeats 5] [--no-sda]``
"""

from __future__ import annotations

import sys

from campaigns.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--json", *sys.argv[1:]]))
