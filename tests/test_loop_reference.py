"""Results do not move by accident: the batched loop against a stored reference.

``tests/data/loop_reference.npz`` holds the loop's outputs on 8 mixed cases x 200 steps for every
preset and gain path, made by ``tests/data/make_loop_reference.py`` with the code before the
architecture restructure (commit 179d741). The restructured loop must reproduce it bit for bit
on this machine; the assertion's floor, for a machine whose XLA build fuses differently, is the
one the project accepts for a refactor: identical accept/reject decisions and every float within
1e-12 relative (docs/architecture.md).
"""

import importlib.util
import pathlib

import numpy as np
import pytest

DATA = pathlib.Path(__file__).parent / "data"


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
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=0.0, err_msg=key)
    # on the development machine every array is bit-identical; say which moved if any did
    print("bitwise identical" if not moved else f"within 1e-12 but not bitwise: {moved}")
