"""The paper's two Monte Carlo tests at full size (200 cases x 1000 steps), controller ``dmac``.

Thresholds (issue "Campaigns"): mc-alpha-eta: every feasible case converges and the overall rate
is >= the paper's 0.975; mc-altitude-thrust (the paper's layout) and mc-altitude-staircase (the
earlier reading): rate >= 0.98 (paper: 0.885). At a second seed the same thresholds less 2
points must hold (nothing is tuned to seed 0).
"""

import pytest

import campaigns

pytestmark = pytest.mark.slow


SEEDS = pytest.mark.parametrize("seed, margin", [(0, 0.0), (1, 0.02)])


def _run_full(tmp_path, name, seed):
    """The built-in campaign at its full size (200 cases, one chunk, no histories)."""
    c = campaigns.run(name, out=tmp_path / name, seed=seed, histories="none", chunk=200,
                      progress=False)
    s = c.summary()
    assert s["cases"] == 200
    return c, s


@SEEDS
def test_mc_alpha_eta(tmp_path, seed, margin):
    c, s = _run_full(tmp_path, "mc-alpha-eta", seed)
    assert s["rate"] >= 0.975 - margin
    assert s["rate_feasible"] >= 1.0 - margin
    if margin == 0.0:
        cases = c.cases
        assert cases.loc[cases.feasible, "converged"].all()


@SEEDS
@pytest.mark.parametrize("name", ["mc-altitude-thrust", "mc-altitude-staircase"])
def test_mc_altitude_thrust(tmp_path, seed, margin, name):
    _, s = _run_full(tmp_path, name, seed)
    assert s["rate"] >= 0.98 - margin
