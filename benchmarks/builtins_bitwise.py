"""Every built-in campaign, bitwise, between two source trees (the check of issue 33 item 6 and
the re-baselining rule of issue 35 item 3).

``run SRC OUT``: run each built-in campaign with the code of the source tree ``SRC`` (a
checkout, e.g. a ``git worktree add`` of the commit before a change) into ``OUT/NAME``, one
``python -m campaigns.cli campaign run NAME`` process each with ``PYTHONPATH=SRC``, default
options, and print each one's wall time.

``compare A B``: the case tables and histories of every campaign in ``A`` against ``B``
(``pandas.testing.assert_frame_equal(check_exact=True)``), and their manifests' specs and spec
hashes; exit 1 if anything differs. ``--rtol`` reports instead the largest change of every
float column relative to that column's scale (max |x|), for a change that is allowed to move
rounding.

Used on 2026-12-25: ``run`` from a worktree at 55fb7c4 (before the layering) and from main
after it, then ``compare``: 14 of 14 campaigns identical.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def _names(src: Path) -> list[str]:
    return sorted(p.stem for p in (src / "campaigns" / "builtin").glob("*.toml"))


def run(src: Path, out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(src)}
    bad = 0
    for name in _names(src):
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "campaigns.cli", "campaign", "run", name,
                            "--out", str(out / name), "--no-progress"], cwd=src, env=env,
                           capture_output=True, text=True)
        print(f"{name}: rc={p.returncode} {time.perf_counter() - t0:.1f} s", flush=True)
        bad += p.returncode != 0
        if p.returncode:
            print(p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "", flush=True)
    return 1 if bad else 0


def _frame(d: Path, kind: str):
    import pandas as pd

    files = sorted((d / kind).glob("*.parquet"))
    return [f.name for f in files], (pd.concat([pd.read_parquet(f) for f in files],
                                               ignore_index=True) if files else None)


def compare(a: Path, b: Path, rtol: bool = False) -> int:
    import numpy as np
    import pandas as pd

    bad = 0
    for d in sorted(x for x in a.iterdir() if x.is_dir()):
        e = b / d.name
        if not e.is_dir():
            print(f"{d.name}: missing in {b}")
            bad += 1
            continue
        ma, mb = (json.loads((x / "manifest.json").read_text()) for x in (d, e))
        notes = ["spec =" if ma["spec"] == mb["spec"] and ma["spec_hash"] == mb["spec_hash"]
                 else "spec DIFFERS"]
        bad += notes[0] != "spec ="
        for kind in ("cases", "histories"):
            (na, fa), (nb, fb) = _frame(d, kind), _frame(e, kind)
            if na != nb:
                notes.append(f"{kind}: other files")
                bad += 1
                continue
            if fa is None:
                continue
            if rtol:
                worst = 0.0
                for col in fa.columns:
                    if fa[col].dtype.kind == "f":
                        x, y = fa[col].to_numpy(), fb[col].to_numpy()
                        scale = np.nanmax(np.abs(x)) or 1.0
                        worst = max(worst, float(np.nanmax(np.abs(x - y)) / scale))
                notes.append(f"{kind} {fa.shape}: largest change {worst:.3g} of its scale")
                continue
            try:
                pd.testing.assert_frame_equal(fa, fb, check_exact=True)
                notes.append(f"{kind} {fa.shape} identical")
            except AssertionError as exc:
                notes.append(f"{kind} DIFFER: {' '.join(str(exc).split())[:160]}")
                bad += 1
        print(f"{d.name}: " + "; ".join(notes))
    print(f"{bad} differences")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run every built-in with the code of SRC into OUT")
    r.add_argument("src", type=Path)
    r.add_argument("out", type=Path)
    c = sub.add_parser("compare", help="compare two output folders of `run`")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--rtol", action="store_true", help="the largest relative change instead")
    args = ap.parse_args(argv)
    if args.cmd == "run":
        return run(args.src.resolve(), args.out.resolve())
    return compare(args.a, args.b, args.rtol)


if __name__ == "__main__":
    sys.exit(main())
