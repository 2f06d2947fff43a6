"""Sizes the machine cannot hold are refused before any work (issue 21 item 6,
docs/contracts.md §7): memory as well as disk, and the case ids are never materialised for the
whole campaign.

Each refusal is checked through the CLI in process (exit 2, one line naming the field, the
estimate and what is available, no results folder), fast: it happens before sampling,
compilation or the store. The estimate itself (``campaigns.execution.runner.check_memory``) is checked
against given amounts of available memory, so the test does not depend on this machine's.
"""

from __future__ import annotations

import resource
import time

import numpy as np
import pytest
from conftest import main_rc

from campaigns import sampling
from campaigns import specs as S
from campaigns.core import memory
from campaigns.core.errors import BadInput
from campaigns.execution.runner import check_memory


@pytest.mark.parametrize("argv, field", [
    # 1e9 steps: before, the process grew to 23 GB and the kernel's OOM killer ended it
    (["step", "--set", "steps=1000000000"], "steps"),
    (["step", "--set", "steps=100000000", "--histories", "none"], "steps"),
    # 1e12 cases: before, a MemoryError traceback while the draws' case ids were materialised
    (["mc-alpha-eta", "--cases", "1000000000000"], "cases"),
    (["mc-alpha-eta", "--chunk", "100000000"], "chunk"),
])
def test_sizes_refused_before_any_work(argv, field, tmp_path, capsys):
    out = tmp_path / "o"
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    rc = main_rc(["campaign", "run", *argv, "--out", str(out), "--no-progress"])
    wall = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"invalid {field}=" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()
    # nothing was allocated for the run: the peak RSS grew by < 200 MB (a generous bound: the
    # refused runs would need tens of GB to TB), and no compilation happened (< 60 s even on a
    # loaded machine; it takes ~1 s)
    grew_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0
    assert grew_kb < 200_000 and wall < 60, (grew_kb, wall)


def _spec(**over):
    return {**S.load("mc-alpha-eta"), "chunk": 200, **over}


def test_memory_estimate_names_what_changes_it():
    per_case = memory.bytes_per_case(1000, "all")
    fits = memory.BASE_BYTES + 200 * per_case
    check_memory(_spec(), available=fits)                          # exactly enough
    with pytest.raises(BadInput) as exc:
        check_memory(_spec(), available=fits - 1)
    assert exc.value.field == "chunk" and "at most 199 cases per chunk" in exc.value.allowed
    assert "available" in exc.value.allowed
    # two workers need twice the memory (each its own base)
    check_memory(_spec(), workers=2, available=2 * fits)
    with pytest.raises(BadInput, match="at most 199 cases"):
        check_memory(_spec(), workers=2, available=2 * fits - 2)
    # one case with histories does not fit, without them it does: histories named
    lean = memory.bytes_per_case(1000, "none")
    with pytest.raises(BadInput) as exc:
        check_memory(_spec(chunk=1), available=memory.BASE_BYTES + lean + 1)
    assert exc.value.field == "histories"
    # not even one lean case: steps named, with the most that fit
    with pytest.raises(BadInput) as exc:
        check_memory(_spec(chunk=1, histories="none"), available=memory.BASE_BYTES + lean // 2)
    assert exc.value.field == "steps" and "at most about 500 steps" in exc.value.allowed


def test_draw_check_streams_the_case_ids(monkeypatch):
    """The up-front draw check runs in blocks of case ids and finds the same bad draw as a
    check over all ids at once (here blocks of 7 over 40 cases; a normal law wide enough that
    some draw leaves eta_c's range)."""
    spec = S.load("mc-alpha-eta", {"cases": 40, "params.eta_c.std": 0.2})
    with pytest.raises(BadInput) as whole:
        sampling.draw_param(spec, "eta_c", range(40))
    monkeypatch.setattr(sampling.cases, "CHECK_BLOCK", 7)
    seen = []
    real = sampling.draw_param

    def spy(spec_, name, ids):
        ids = list(ids)
        seen.append(len(ids))
        return real(spec_, name, ids)

    monkeypatch.setattr(sampling.cases, "draw_param", spy)  # where check_draws looks
    with pytest.raises(BadInput) as blocks:
        sampling.check_draws(spec)
    assert str(blocks.value) == str(whole.value)
    assert max(seen) <= 7
    # and a campaign whose draws are fine checks every id once
    seen.clear()
    sampling.check_draws(S.load("mc-alpha-eta", {"cases": 40}))
    assert sum(seen) == 40 * 2 and max(seen) == 7   # alpha and eta_c
    assert np.all(np.isfinite(real(S.load("mc-alpha-eta", {"cases": 40}), "alpha", range(40))))
