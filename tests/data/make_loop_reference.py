"""Write tests/data/loop_reference.npz: the batched loop's outputs on a small mixed batch, for
every preset and gain path (tests/test_loop_reference.py compares the current code with it).

Regenerate only on purpose (a change that is meant to move results), and say so in the commit:
``python tests/data/make_loop_reference.py``. The stored file was made with the code before the
architecture restructure (commit 179d741), so the test pins the restructure to it.
"""

import pathlib
import sys

import numpy as np

import sfrj  # noqa: F401
from sfrj import loop
from surrogate import default_table

OUT = pathlib.Path(__file__).with_name("loop_reference.npz")
#: history fields kept (the full StepOut is larger than a test file should be)
FIELDS = ("thrust", "u", "K", "gain_accepted", "dc_gain", "z", "r_3", "p_t4")
VARIANTS = (("dmac", "hewer"), ("dmac", "sda"), ("dmac", "none"), ("dmac-paper", "hewer"),
            ("dmac-paper", "sda"), ("pi", "hewer"))


def cases():
    rng = np.random.default_rng(0)
    n = 8
    return loop.make_cases(command=np.full(200, 100.0), alpha=rng.normal(4.44e-7, 4.44e-8, n),
                           eta_c=rng.normal(0.75, 0.05, n), altitude=rng.uniform(23e3, 36e3, n),
                           case_id=np.arange(n))


def run():
    eq, c = default_table(), cases()
    out = {}
    for name, gain in VARIANTS:
        # explicit options, not just the preset: a preset may change on purpose (dmac-paper now
        # reads sigma_v as a variance and uses SDA-30), the reference pins the code paths
        gain_opt = {} if name == "pi" else {"gain": gain}
        ccfg = loop.replace(loop.PRESETS[name], noise_variance=False, **gain_opt)
        hist, summ = loop.simulate(c, loop.LoopConfig(n_steps=200, controller=ccfg), eq)
        for f in FIELDS:
            out[f"{name}/{gain}/{f}"] = np.asarray(getattr(hist, f))
        for f in summ._fields:
            out[f"{name}/{gain}/summary.{f}"] = np.asarray(getattr(summ, f))
    return out


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1] if len(sys.argv) > 1 else OUT, **run())
