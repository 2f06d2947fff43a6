"""Sampling: each case's stream from (seed, case id) alone."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from campaigns import specs as S
from campaigns.core.errors import BadInput
from campaigns.sampling.cases import check_draws, draw_param, sample_cases
from campaigns.specs import ENGINE_COLUMNS


def _fake_reachable(alt, *, mach, equilibrium):
    alt = np.asarray(alt, float)
    return 100.0 - (alt - 30e3) * 1e-2, 150.0 - (alt - 30e3) * 1e-2


def test_columns_and_nominal_values():
    s = S.load("step", {"cases": 3})
    df = sample_cases(s, range(3))
    assert tuple(df.columns) == ENGINE_COLUMNS
    assert df["case_id"].tolist() == [0, 1, 2]
    assert (df["alpha"] == 4.44e-7).all() and (df["eta_c"] == 0.75).all()
    assert (df["altitude_m"] == 30e3).all() and (df["controller"] == "dmac").all()
    assert df["commands_N"].tolist() == [[100.0]] * 3
    assert df["segment_steps"].tolist() == [[1000]] * 3
    assert (df["lam"] == 0.999).all() and (df["sigma_v"] == 1e-3).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), ids=st.lists(st.integers(0, 500), min_size=1, max_size=8,
                                                   unique=True))
def test_case_inputs_depend_on_seed_and_case_id_alone(seed, ids):
    s = S.load("mc-alpha-eta", {"seed": seed, "cases": 501})
    together = sample_cases(s, ids).set_index("case_id")
    for c in ids:
        alone = sample_cases(s, [c]).set_index("case_id")
        assert together.loc[c, "alpha"] == alone.loc[c, "alpha"]
        assert together.loc[c, "eta_c"] == alone.loc[c, "eta_c"]


def test_streams_are_independent_per_parameter():
    a = S.load("mc-alpha-eta", {"cases": 50})
    b = S.load("mc-alpha-eta", {"cases": 50, "params.eta_c": 0.75})   # eta_c now fixed
    np.testing.assert_array_equal(draw_param(a, "alpha", range(50)),
                                  draw_param(b, "alpha", range(50)))
    c = S.load("mc-alpha-eta", {"cases": 50, "seed": 1})
    assert not np.array_equal(draw_param(a, "alpha", range(50)),
                              draw_param(c, "alpha", range(50)))


def test_distributions_moments_and_bounds():
    n = 4000
    s = S.load("step", {"cases": n, "params.eta_c": {"dist": "truncnorm", "mean": 0.75,
                                                      "std": 0.05, "lo": 0.7, "hi": 0.8},
                        "params.altitude_m": {"dist": "uniform", "lo": 23e3, "hi": 36e3},
                        "params.alpha": {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8}})
    eta = draw_param(s, "eta_c", range(n))
    alt = draw_param(s, "altitude_m", range(n))
    alpha = draw_param(s, "alpha", range(n))
    assert eta.min() >= 0.7 and eta.max() <= 0.8
    assert alt.min() >= 23e3 and alt.max() <= 36e3
    assert abs(alt.mean() - 29.5e3) < 200
    assert abs(alpha.mean() / 4.44e-7 - 1) < 0.01 and abs(alpha.std() / 4.44e-8 - 1) < 0.05


def test_normal_draw_outside_range_is_bad_input():
    s = S.load("step", {"cases": 200, "params.eta_c": {"dist": "normal", "mean": 0.95,
                                                        "std": 0.1}})
    with pytest.raises(BadInput) as exc:
        check_draws(s)
    assert exc.value.field == "params.eta_c" and "truncnorm" in str(exc.value)


def test_sweep_cases_cycle_through_points():
    s = S.load("sensitivity", {"cases": 22})
    df = sample_cases(s, range(22))
    pts = S.sweep_points(s)
    for row in df.itertuples(index=False):
        name, value = pts[row.case_id % 20]
        assert row.varied == name and row.varied_value == value
        assert getattr(row, name) == value
        for other in ("lam", "R_theta", "R_1", "R_2", "sigma_v"):
            if other != name:
                assert getattr(row, other) == S.PARAMS[other][0]


def test_reachable_uniform_commands_inside_the_margin():
    s = S.load("mc-altitude-staircase", {"cases": 40})
    df = sample_cases(s, range(40), reachable=_fake_reachable)
    lo, hi = _fake_reachable(df["altitude_m"], mach=3.25, equilibrium="table")
    for c, a, b in zip(df["commands_N"], lo, hi, strict=True):
        assert len(c) == 5
        w = b - a
        assert all(a + 0.05 * w <= x <= b - 0.05 * w for x in c)
    # the same case in another batch draws the same commands
    one = sample_cases(s, [17], reachable=_fake_reachable)
    assert one["commands_N"].iloc[0] == df["commands_N"].iloc[17]
    with pytest.raises(ValueError):
        sample_cases(s, [0])


def test_grouped_altitude_and_per_case_commands():
    """The paper's MC2 layout: cases 5j..5j+4 share altitude draw j (from (seed, j)), each case
    draws its own command (from (seed, case id)); a case's inputs do not depend on its batch."""
    s = S.load("mc-altitude-thrust", {"cases": 40})
    df = sample_cases(s, range(40), reachable=_fake_reachable)
    alt = df["altitude_m"].to_numpy()
    assert np.all(alt.reshape(8, 5) == alt[::5, None])             # shared within a group
    assert len(np.unique(alt)) == 8                                 # distinct across groups
    assert all(len(c) == 1 for c in df["commands_N"])
    assert len({c[0] for c in df["commands_N"]}) == 40              # a command per case
    # group j's altitude is the draw a per-case spec makes for case id j
    ungrouped = S.load("mc-altitude-staircase", {"cases": 40})
    np.testing.assert_array_equal(alt[::5], draw_param(ungrouped, "altitude_m", range(8)))
    # the same case alone (or in another batch) draws the same altitude and command
    for c in (0, 7, 39):
        one = sample_cases(s, [c], reachable=_fake_reachable)
        assert one["altitude_m"].iloc[0] == alt[c]
        assert one["commands_N"].iloc[0] == df["commands_N"].iloc[c]
    # another seed, other draws
    s1 = S.load("mc-altitude-thrust", {"cases": 40, "seed": 1})
    assert not np.array_equal(draw_param(s1, "altitude_m", range(40)), alt)


def test_margin_modes():
    """width: [a + m w, b - m w]; relative: [(1 + m) a, (1 - m) b]; the same uniform draw."""
    base = {"cases": 200, "commands.margin": 0.05}
    w = sample_cases(S.load("mc-altitude-thrust", base), range(200), reachable=_fake_reachable)
    r = sample_cases(S.load("mc-altitude-thrust", {**base, "commands.margin_mode": "relative"}),
                     range(200), reachable=_fake_reachable)
    a, b = _fake_reachable(w["altitude_m"], mach=3.25, equilibrium="table")
    xw = np.array([c[0] for c in w["commands_N"]])
    xr = np.array([c[0] for c in r["commands_N"]])
    uw = (xw - (a + 0.05 * (b - a))) / (0.9 * (b - a))
    ur = (xr - 1.05 * a) / (0.95 * b - 1.05 * a)
    np.testing.assert_allclose(uw, ur, atol=1e-12)                  # the same draw, mapped
    assert uw.min() >= 0 and uw.max() <= 1 and uw.min() < 0.05 and uw.max() > 0.95
    # at this range (a ~ 100 N, w ~ 50 N) the relative margin (5 N low, 7.5 N high) differs
    assert not np.allclose(xw, xr)
    # a margin that leaves nothing is refused, naming the field
    with pytest.raises(BadInput) as exc:
        sample_cases(S.load("mc-altitude-thrust", {"cases": 5, "commands.margin": 0.45,
                                                   "commands.margin_mode": "relative"}),
                     range(5), reachable=_fake_reachable)
    assert exc.value.field == "commands.margin"


@pytest.mark.parametrize("dist", [
    {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8},
    {"dist": "normal", "mean": 0.75, "std": 0.05},
    {"dist": "uniform", "lo": 23e3, "hi": 36e3},
    {"dist": "uniform", "lo": 0.3, "hi": 0.31},
])
def test_direct_draws_are_scipys(dist):
    """The direct normal/uniform draw (campaigns.sampling.laws.direct_draw) is bit for bit scipy's frozen
    ``rvs`` on the same generator."""
    from campaigns.sampling.laws import case_rng
    from campaigns.sampling.laws import direct_draw as _direct
    from campaigns.specs import frozen

    law, direct = frozen(dist), _direct(dist)
    for c in range(0, 3000, 7):
        a = law.rvs(random_state=case_rng(11, c, 2))
        b = direct(case_rng(11, c, 2))
        assert np.float64(a).tobytes() == np.float64(b).tobytes(), (c, a, b)
