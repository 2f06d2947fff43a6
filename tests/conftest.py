"""Shared fixtures. JAX runs in float64 (enabled by importing sfrj)."""

import os
import shutil
import subprocess

import pytest

import sfrj  # noqa: F401


@pytest.fixture(scope="session")
def cantera_eq():
    from surrogate import CanteraModel

    return CanteraModel()


@pytest.fixture
def small_tmpfs(tmp_path):
    """``mount(size)``: a freshly mounted tmpfs of ``size`` (e.g. "1m") under ``tmp_path``, a
    disk that fills up (and can be remounted read-only) for root too; unmounted afterwards.
    Skips where this machine gives no mount rights."""
    mounted = []

    def mount(size: str):
        if os.geteuid() != 0 or shutil.which("mount") is None:
            pytest.skip("mounting a tmpfs needs root")
        mnt = tmp_path / f"mnt{len(mounted)}"
        mnt.mkdir()
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                           capture_output=True, text=True)
        if p.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
        mounted.append(mnt)
        return mnt

    yield mount
    for mnt in mounted:
        subprocess.run(["umount", str(mnt)], check=False)


def fill_disk(mnt, leave: int = 0) -> None:
    """Fill the filesystem at ``mnt`` to ENOSPC (file ``filler``), then free ``leave`` bytes."""
    path = os.path.join(mnt, "filler")
    with open(path, "ab", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == 28, exc
    os.truncate(path, max(os.path.getsize(path) - leave, 0))
