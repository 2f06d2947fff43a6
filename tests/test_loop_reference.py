"""Results do not move by accident: the batched loop against a stored reference.

``tests/data/loop_reference.npz`` holds the loop's outputs on 8 mixed cases x 200 steps for every
preset and gain path, made by ``tests/data/make_loop_reference.py`` with the code before the
architecture restructure (commit 179d741). The restructured loop must reproduce it bit for bit
on the machine that made it; the assertion's floor, for a machine whose XLA build or CPU fuses
differently (with or without FMA units: an AMD EPYC moved ``dmac/sda/z`` by 2e-17 absolute, 1e-10
relative to values near zero), is the one the project accepts for a refactor: identical
accept/reject decisions (every boolean and integer output exactly) and every float within 1e-12
(the paper's DMAC on its SDA gain: 1e-8, see FLOOR_PAPER_SDA) of its series' scale (the largest magnitude of that output over the case's steps, per channel),
not of each element: a tracking error that crosses zero has no relative digits to keep there
(a plant residual, relative already and at round-off, has scale 1) (docs/architecture.md).
"""

import importlib.util
import pathlib

import numpy as np
import pytest

DATA = pathlib.Path(__file__).parent / "data"
#: the floor, relative to each series' scale (observed on an AMD EPYC: at most 4e-14)
FLOOR = 1e-12
#: the paper's DMAC on its SDA-30 gain (no sign guard, range bounds): the gains of nearly
#: singular identified models amplify the last digit's difference ~1e7 over the 200 steps
#: (observed on an AMD EPYC: K 3.7e-9, thrust 2.8e-10 of scale), its decisions still identical
FLOOR_PAPER_SDA = 1e-8


def _maker():
    spec = importlib.util.spec_from_file_location("make_loop_reference",
                                                  DATA / "make_loop_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def now_and_then():
    ref = dict(np.load(DATA / "loop_reference.npz"))
    return _maker().run(), ref


def test_every_variant_reproduces_the_stored_reference(now_and_then):
    now, ref = now_and_then
    assert set(ref) <= set(now), sorted(set(ref) - set(now))  # outputs added later are free
    moved = []
    for key, want in ref.items():
        got = now[key]
        assert got.shape == want.shape, key
        if want.dtype == bool or want.dtype.kind in "iu":
            np.testing.assert_array_equal(got, want, err_msg=key)
            continue
        if not np.array_equal(got, want, equal_nan=True):
            moved.append(key)
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=key)
            # each series' scale: its largest magnitude over the steps (axis 1: [case, step, ...]);
            # a plant residual is relative already (|dp_4| / p_4, at round-off): its scale is 1
            if key.endswith("residual"):
                scale = np.ones_like(want)
            elif want.ndim >= 2:
                scale = np.nanmax(np.abs(want), axis=1, keepdims=True)
            else:
                scale = np.abs(want)
            err = np.abs(np.where(np.isnan(want), 0.0, got - want))
            floor = FLOOR_PAPER_SDA if key.startswith("dmac-paper/sda/") else FLOOR
            worst = np.max(err - floor * scale)
            assert worst <= 0.0, (f"{key}: moved by up to {np.max(err):.3g}, beyond {floor:g} of "
                                  f"its series' scale")
    # on the development machine every array is bit-identical; say which moved if any did
    print("bitwise identical" if not moved else f"within 1e-12 but not bitwise: {moved}")
