"""The paper's two Monte Carlo tests at full size (200 cases x 1000 steps), controller ``dmac``.

Thresholds (issue "Campaigns"): mc-alpha-eta: every feasible case converges and the overall rate
is >= the paper's 0.975; mc-altitude-thrust: rate >= 0.98 (paper: 0.885). At a second seed the
same thresholds less 2 points must hold (nothing is tuned to seed 0).
"""

import pytest

import campaigns

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("seed, margin", [(0, 0.0), (1, 0.02)])
def test_mc_alpha_eta(tmp_path, seed, margin):
    c = campaigns.run("mc-alpha-eta", out=tmp_path / "mc1", seed=seed, histories="none",
                      chunk=200, progress=False)
    s = c.summary()
    assert s["cases"] == 200
    assert s["rate"] >= 0.975 - margin
    assert s["rate_feasible"] >= 1.0 - margin
    if margin == 0.0:
        cases = c.cases
        assert cases.loc[cases.feasible, "converged"].all()


@pytest.mark.parametrize("seed, margin", [(0, 0.0), (1, 0.02)])
def test_mc_altitude_thrust(tmp_path, seed, margin):
    c = campaigns.run("mc-altitude-thrust", out=tmp_path / "mc2", seed=seed, histories="none",
                      chunk=200, progress=False)
    s = c.summary()
    assert s["cases"] == 200
    assert s["rate"] >= 0.98 - margin
