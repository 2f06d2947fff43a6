"""``make demo``: the paper's story on the shipped table.

Prints the cruise operating point and the thrust envelope, then runs the paper's experiments
(step, double step, the two Monte Carlo campaigns) with the project's ``dmac`` controller into
``results/``, with figures and summaries.
"""

from __future__ import annotations

import sys

from .cli import main as sfrj


def run(argv=None) -> int:
    out = "results"
    print("== cruise operating point (30 km, Mach 3.25, r0 53.58 mm, r3 59.2 mm) ==", flush=True)
    sfrj(["plant"])
    print("\n== thrust envelope over the cowl travel and the burn ==", flush=True)
    sfrj(["envelope"])
    for name in ("step", "double-step", "mc-alpha-eta", "mc-altitude-thrust"):
        print(f"\n== campaign {name} (controller dmac) ==", flush=True)
        rc = sfrj(["campaign", "run", name, "--out", f"{out}/{name}"])
        if rc != 0:
            return rc
        sfrj(["plot", f"{out}/{name}", "--out", f"{out}/{name}.png"])
        print(f"figure: {out}/{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(run())
