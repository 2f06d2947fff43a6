"""The laws from scipy.stats (issue 36 item 7, docs/contracts.md §4.2): ``lognormal`` (median,
sigma), ``beta`` (a, b, lo, hi), ``triangular`` (lo, mode, hi) and ``choice`` (values, weights).

For each law: (a) the resolved law and its refusals, each naming its field; (b) the draws of
``draw_param`` against scipy.stats (KS, or chi-square for the discrete choice, on 2000 draws at
p > 0.01) and bit for bit ``frozen(dist).rvs(random_state=case_rng(seed, i, stream))``; (c) a
sobol design's column is ``from_unit(law, u)``; (d) reliability's standard space is
``from_normal``; (e) the published JSON Schema accepts each law and refuses bad ones. No
campaign is run (no JAX compilation).
"""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from scipy import stats

from campaigns import specs as S
from campaigns.core.errors import BadInput
from campaigns.sampling import designs as D
from campaigns.sampling.cases import check_draws, draw_param, sample_cases
from campaigns.sampling.laws import STREAMS, case_rng
from campaigns.sampling.standard import from_normal, from_unit, standard_space
from campaigns.specs import frozen, schema
from campaigns.specs.fields import ChoiceLaw, is_constant, random_params, support_is, support_max

VALIDATOR = jsonschema.Draft202012Validator(json.loads(schema.SCHEMA_PATH.read_text()))

#: one new law per parameter (every support inside the parameter's physical range)
LAWS = {
    "alpha": {"dist": "lognormal", "median": 4.44e-7, "sigma": 0.1},
    "eta_c": {"dist": "beta", "a": 2.0, "b": 5.0, "lo": 0.6, "hi": 0.9},
    "altitude_m": {"dist": "triangular", "lo": 23e3, "mode": 30e3, "hi": 36e3},
    "lam": {"dist": "choice", "values": [0.999, 0.99, 0.995], "weights": [1.0, 2.0, 1.0]},
}
NAMES = list(LAWS)


def _spec(**over):
    return S.load("step", {**{f"params.{k}": v for k, v in LAWS.items()}, **over})


def _scipy(name: str):
    """The law as scipy.stats writes it (the documented parametrizations)."""
    d = LAWS[name]
    if d["dist"] == "lognormal":
        return stats.lognorm(s=d["sigma"], scale=np.exp(np.log(d["median"])))
    if d["dist"] == "beta":
        return stats.beta(d["a"], d["b"], loc=d["lo"], scale=d["hi"] - d["lo"])
    if d["dist"] == "triangular":
        return stats.triang(c=(d["mode"] - d["lo"]) / (d["hi"] - d["lo"]), loc=d["lo"],
                            scale=d["hi"] - d["lo"])
    w = np.asarray(d["weights"]) / np.sum(d["weights"])
    return stats.rv_discrete(values=(d["values"], w))


def _resolve_law(name, law):
    return S.resolve({"name": "x", "steps": 60, "convergence": {"window": 10},
                      "params": {name: law}})["params"][name]


# ----------------------------------------------------------------------------- (a) resolution


def test_the_laws_resolve_as_given():
    s = _spec()
    for name, law in LAWS.items():
        assert s["params"][name].as_dict() == law
    assert random_params(s) == NAMES
    # equal weights when absent; integers read as numbers
    law = _resolve_law("lam", {"dist": "choice", "values": [1, 0.5]})
    assert law.as_dict() == {"dist": "choice", "values": [1.0, 0.5]}
    c = frozen(law)
    assert list(c.values) == [0.5, 1.0] and list(c.weights) == [0.5, 0.5]
    # group is accepted as by the other laws
    assert _resolve_law("alpha", {**LAWS["alpha"], "group": 5})["group"] == 5


@pytest.mark.parametrize("name, law, field", [
    ("alpha", {"dist": "lognormal", "median": 0.0, "sigma": 0.1}, "params.alpha.median"),
    ("alpha", {"dist": "lognormal", "median": 1e-5, "sigma": 0.1}, "params.alpha.median"),
    ("alpha", {"dist": "lognormal", "median": 4e-7, "sigma": -0.1}, "params.alpha.sigma"),
    ("alpha", {"dist": "lognormal", "median": 4e-7}, "params.alpha.sigma"),
    ("alpha", {"dist": "lognormal", "median": 4e-7, "sigma": 0.1, "mu": -14.6},
     "params.alpha.mu"),
    ("eta_c", {"dist": "beta", "a": 0.0, "b": 2.0, "lo": 0.6, "hi": 0.9}, "params.eta_c.a"),
    ("eta_c", {"dist": "beta", "a": 2.0, "b": -1.0, "lo": 0.6, "hi": 0.9}, "params.eta_c.b"),
    ("eta_c", {"dist": "beta", "a": 2.0, "b": 2.0, "lo": 0.9, "hi": 0.6}, "params.eta_c.lo"),
    ("eta_c", {"dist": "beta", "a": 2.0, "b": 2.0, "lo": 0.6, "hi": 1.2}, "params.eta_c.hi"),
    ("eta_c", {"dist": "beta", "a": 2.0, "b": 2.0, "lo": 0.0, "hi": 0.9}, "params.eta_c.lo"),
    ("altitude_m", {"dist": "triangular", "lo": 23e3, "mode": 37e3, "hi": 36e3},
     "params.altitude_m.mode"),
    ("altitude_m", {"dist": "triangular", "lo": 25e3, "mode": 24e3, "hi": 36e3},
     "params.altitude_m.mode"),
    ("altitude_m", {"dist": "triangular", "lo": 19e3, "mode": 24e3, "hi": 36e3},
     "params.altitude_m.lo"),
    ("altitude_m", {"dist": "triangular", "lo": 30e3, "mode": 30e3, "hi": 25e3},
     "params.altitude_m.lo"),
    ("lam", {"dist": "choice", "values": []}, "params.lam.values"),
    ("lam", {"dist": "choice", "values": [0.99, 1.5]}, "params.lam.values[1]"),
    ("lam", {"dist": "choice", "values": [0.99, 0.9], "weights": [1.0]}, "params.lam.weights"),
    ("lam", {"dist": "choice", "values": [0.99, 0.9], "weights": [1.0, 0.0]},
     "params.lam.weights[1]"),
    ("lam", {"dist": "choice", "values": [0.99, 0.9], "weights": [1.0, -2.0]},
     "params.lam.weights[1]"),
    ("lam", {"dist": "choice", "values": 0.99}, "params.lam.values"),
    ("lam", {"dist": "choice"}, "params.lam.values"),
])
def test_bad_laws_name_their_field(name, law, field):
    with pytest.raises(BadInput) as exc:
        _resolve_law(name, law)
    assert exc.value.field == field, exc.value


def test_constant_laws_and_supports():
    cases = [({"dist": "lognormal", "median": 2.0, "sigma": 0.0}, 2.0),
             ({"dist": "beta", "a": 2.0, "b": 3.0, "lo": 2.0, "hi": 2.0}, 2.0),
             ({"dist": "triangular", "lo": 2.0, "mode": 2.0, "hi": 2.0}, 2.0),
             ({"dist": "choice", "values": [2.0, 2.0]}, 2.0)]
    for law, x in cases:
        assert is_constant(law) and frozen(law) is None and support_is(law, x), law
        assert support_max(law) == x
    assert support_max(LAWS["alpha"]) == np.inf
    assert support_max(LAWS["lam"]) == 0.999 and support_max(LAWS["eta_c"]) == 0.9
    assert not any(is_constant(law) or support_is(law, 0.6) for law in LAWS.values())
    # a constant new law draws its value and is not a random parameter
    s = S.load("step", {"params.R_1": {"dist": "choice", "values": [2.0]},
                        "params.R_2": {"dist": "lognormal", "median": 3.0, "sigma": 0.0}})
    assert random_params(s) == []
    assert list(draw_param(s, "R_1", range(3))) == [2.0] * 3
    assert list(draw_param(s, "R_2", range(3))) == [3.0] * 3


def test_existing_laws_are_unchanged():
    """The old laws' frozen distributions, constants and random parameters are today's."""
    old = {"normal": {"dist": "normal", "mean": 1.0, "std": 0.5},
           "truncnorm": {"dist": "truncnorm", "mean": 1.0, "std": 0.5, "lo": 0.5, "hi": 2.0},
           "uniform": {"dist": "uniform", "lo": 1.0, "hi": 2.0}}
    for law in old.values():
        assert not is_constant(law)
    assert frozen({"dist": "normal", "mean": 1.0, "std": 0.0}) is None
    assert frozen({"dist": "uniform", "lo": 1.0, "hi": 1.0}) is None
    assert frozen({"dist": "fixed", "value": 1.0}) is None
    u = np.linspace(0.01, 0.99, 7)
    np.testing.assert_array_equal(frozen(old["normal"]).ppf(u), stats.norm(1.0, 0.5).ppf(u))


# ----------------------------------------------------------------------------- (b) draws


@pytest.mark.parametrize("name", NAMES)
def test_draws_follow_the_scipy_law(name):
    s = _spec(cases=2000)
    x = draw_param(s, name, range(2000))
    ref = _scipy(name)
    if name == "lam":  # discrete: chi-square of the frequencies
        values = sorted(LAWS[name]["values"])
        counts = np.array([np.sum(x == v) for v in values])
        assert counts.sum() == 2000
        res = stats.chisquare(counts, 2000 * ref.pmf(values))
    else:
        res = stats.kstest(x, ref.cdf)
    assert res.pvalue > 0.01, (name, res)
    # bit for bit: each case's draw is its frozen law's rvs on the case's own stream
    law = frozen(s["params"][name])
    first = [law.rvs(random_state=case_rng(s["seed"], i, STREAMS[name])) for i in range(50)]
    np.testing.assert_array_equal(x[:50], first)
    # and scipy's own law (its parametrization as documented) draws the same numbers
    theirs = [ref.rvs(random_state=case_rng(s["seed"], i, STREAMS[name])) for i in range(50)]
    np.testing.assert_allclose(x[:50], theirs, rtol=1e-15, atol=0)
    # the case's draw does not depend on the other cases asked for
    assert draw_param(s, name, [7])[0] == x[7]


def test_choice_quantile_matches_scipy_rv_discrete():
    law = ChoiceLaw([3.0, 1.0, 2.0], [1.0, 2.0, 1.0])
    ref = stats.rv_discrete(values=([1.0, 2.0, 3.0], [0.5, 0.25, 0.25]))
    u = np.array([1e-9, 0.2, 0.5, 0.6, 0.75, 0.8, 1 - 1e-9])
    np.testing.assert_array_equal(law.ppf(u), ref.ppf(u))
    # isf through the upper tail's own sums: isf(1 - u) = ppf(u) away from the atoms' edges
    np.testing.assert_array_equal(law.isf(1.0 - u), law.ppf(u))
    assert law.isf(1e-300) == 3.0 and law.ppf(0.0) == 1.0 and law.ppf(1.0) == 3.0
    np.testing.assert_array_equal(law.cdf([0.5, 1.0, 2.5, 3.0]), [0.0, 0.5, 0.75, 1.0])
    assert law.mean() == pytest.approx(ref.mean()) and law.std() == pytest.approx(ref.std())


def test_lognormal_draws_beyond_a_finite_range_are_refused():
    """Like a normal law, a lognormal law's draws are checked when sampled (its upper tail is
    unbounded): before any case runs, naming the parameter."""
    s = S.load("step", {"cases": 200, "params.alpha": {"dist": "lognormal", "median": 4e-6,
                                                          "sigma": 0.5}})
    with pytest.raises(BadInput) as exc:
        check_draws(s)
    assert exc.value.field == "params.alpha" and "truncnorm" in exc.value.allowed


# ----------------------------------------------------------------------------- (c), (d) quantiles


def test_sobol_columns_are_the_quantile_map():
    s = _spec(cases=256, sampling="sobol")
    df = sample_cases(s, range(256))
    u = D.unit_design(s)
    assert random_params(s) == NAMES and u.shape == (256, 4)
    for j, name in enumerate(NAMES):
        law = frozen(s["params"][name])
        np.testing.assert_array_equal(df[name].to_numpy(), from_unit(law, u[:, j]))
        if name != "lam":
            np.testing.assert_allclose(df[name].to_numpy(), _scipy(name).ppf(u[:, j]),
                                       rtol=1e-12, atol=0)
        else:
            np.testing.assert_array_equal(df[name].to_numpy(), _scipy(name).ppf(u[:, j]))


def test_standard_space_is_from_normal():
    s = _spec()
    space = standard_space(s)
    assert space.names == NAMES
    z = np.random.default_rng(5).standard_normal((500, 4)) * 2.0
    x, clipped = space.to_physical(z)
    assert not clipped.any()
    for j, name in enumerate(NAMES):
        law = frozen(s["params"][name])
        np.testing.assert_array_equal(x[:, j], from_normal(law, z[:, j]))
        ref = _scipy(name).ppf(stats.norm.cdf(z[:, j]))
        if name == "lam":
            np.testing.assert_array_equal(x[:, j], ref)
        else:
            np.testing.assert_allclose(x[:, j], ref, rtol=1e-9, atol=0)
    # far in the lognormal's upper tail a point is clipped to alpha's edge
    x, clipped = space.to_physical(np.array([[40.0, 0.0, 0.0, 0.0]]))
    assert clipped[0] and x[0, 0] == 4.44e-6


# ----------------------------------------------------------------------------- (e) JSON Schema


def test_the_json_schema_accepts_the_laws_and_refuses_bad_ones():
    base = {"name": "x", "steps": 60, "convergence": {"window": 10}}
    for name, law in LAWS.items():
        raw = {**base, "params": {name: law}}
        assert not list(VALIDATOR.iter_errors(raw)), (name, law)
        assert not list(VALIDATOR.iter_errors({**base, "params": {name: {**law, "group": 2}}}))
    assert VALIDATOR.is_valid({**base, "params": {"lam": {"dist": "choice", "values": [1]}}})
    bad = {"alpha": [{"dist": "lognormal", "median": 4e-7, "sigma": -1.0},
                     {"dist": "lognormal", "median": 1.0, "sigma": 0.1},
                     {"dist": "lognormal", "median": 4e-7, "sigma": 0.1, "mean": 1.0}],
           "eta_c": [{"dist": "beta", "a": 0.0, "b": 1.0, "lo": 0.6, "hi": 0.9},
                     {"dist": "beta", "a": 1.0, "b": 1.0, "lo": 0.6, "hi": 1.9},
                     {"dist": "beta", "a": 1.0, "lo": 0.6, "hi": 0.9}],
           "altitude_m": [{"dist": "triangular", "lo": 23e3, "mode": 41e3, "hi": 36e3},
                          {"dist": "triangular", "lo": 23e3, "hi": 36e3}],
           "lam": [{"dist": "choice", "values": []},
                   {"dist": "choice", "values": [0.99, 2.0]},
                   {"dist": "choice", "values": [0.99], "weights": [-1.0]},
                   {"dist": "choice", "values": "0.99"}]}
    for name, laws in bad.items():
        for law in laws:
            raw = {**base, "params": {name: law}}
            assert not VALIDATOR.is_valid(raw), (name, law)
            with pytest.raises(BadInput) as exc:
                S.resolve(raw)
            assert exc.value.field.startswith(f"params.{name}"), (law, exc.value)
