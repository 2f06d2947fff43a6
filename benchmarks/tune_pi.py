"""Tune the fixed-gain PI baselines from the plant (docs/controller.md §12) and print the gains.

    PYTHONPATH=. .venv/bin/python benchmarks/tune_pi.py [--write]

Prints the nominal slope, the loop-gain products shared with ``pi`` and each baseline's gains
(and the nominal poles they give); ``--write`` regenerates ``sfrj/control/_pi_tuned.py``, the
numbers the presets use (:func:`sfrj.control.tuning.tune` on the shipped table).
"""

from __future__ import annotations

import argparse
import pathlib

from sfrj.control import tuning
from surrogate import default_table

OUT = pathlib.Path(__file__).resolve().parents[1] / "sfrj" / "control" / "_pi_tuned.py"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {OUT.name}")
    args = ap.parse_args(argv)
    t = tuning.tune(default_table())
    print(f"nominal point 30 km, Mach 3.25: F0 = {t['F0']:.6g} N, s0 = dF/du = {t['s0']:.6g} "
          f"N/mm, envelope width W0 = {t['W0']:.6g} N, pi's slope g = 2 s0/W0 = {t['g_pi']:.6g}")
    print(f"loop-gain products (pi's): g kp = {t['LP']:.6g}, g ki = {t['LI']:.6g}; poles "
          + ", ".join(f"{p:.4f}" for p in tuning.poles(t["LP"], t["LI"])))
    print(f"pi-raw        kp = {t['KP_RAW']:.10g} mm/N, ki = {t['KI_RAW']:.10g} mm/N")
    print(f"pi-normalized kp = {t['KP_REL']:.10g} mm,   ki = {t['KI_REL']:.10g} mm")
    print(f"pi-scheduled  kp = {t['LP']:.10g} / s(h, M), ki = {t['LI']:.10g} / s(h, M); s on "
          f"{len(t['ALTITUDES_M'])} altitudes x {len(t['MACHS'])} Mach numbers, "
          f"{min(map(min, t['SLOPES'])):.4g} .. {max(map(max, t['SLOPES'])):.4g} N/mm")
    if args.write:
        OUT.write_text(tuning.render(t))
        print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
