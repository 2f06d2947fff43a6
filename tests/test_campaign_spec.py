"""Campaign specs: built-ins, overrides, and up-front validation naming the field."""

import json

import pytest

from campaigns import specs as S
from campaigns.core.errors import BadInput

BUILTINS = ("step", "double-step", "sensitivity", "mc-alpha-eta", "mc-altitude-thrust",
            "mc-altitude-staircase", "full-burn", "climb-23-36", "mach-ramp", "actuator-lag",
            "fuel-lag", "sensor-noise", "faults", "grid-r1-r2")


def test_builtins_resolve_and_are_idempotent():
    assert tuple(sorted(BUILTINS)) == tuple(S.builtin_names())
    for name in BUILTINS:
        s = S.load(name)
        assert s["name"] == name
        assert S.resolve(s) == s                      # a stored spec re-resolves to itself
        json.dumps(s.as_dict())                       # JSON-serializable (the plain dict)
        assert sum(s["commands"]["segment_steps"]) == s["steps"]


def test_builtin_contents_match_product_md():
    mc = S.load("mc-alpha-eta")
    assert mc["cases"] == 200 and mc["seed"] == 0 and mc["dt_s"] == 0.05 and mc["mach"] == 3.25
    assert mc["params"]["alpha"] == {"dist": "normal", "mean": 4.44e-7, "std": 4.44e-8}
    assert mc["params"]["eta_c"] == {"dist": "normal", "mean": 0.75, "std": 0.05}
    assert mc["params"]["altitude_m"] == {"dist": "fixed", "value": 30000.0}
    assert mc["convergence"] == {"tol": 0.01, "window": 50}
    # the paper's MC2: 40 altitude draws x 5 single-step cases (groups of 5 share an altitude)
    alt = S.load("mc-altitude-thrust")
    assert alt["cases"] == 200 and alt["steps"] == 1000
    assert alt["params"]["altitude_m"] == {"dist": "uniform", "lo": 23000.0, "hi": 36000.0,
                                           "group": 5}
    assert alt["commands"] == {"rule": "reachable-uniform", "n_commands": 1, "margin": 0.05,
                               "margin_mode": "width", "segment_steps": [1000]}
    # the earlier reading: 200 altitudes, a five-command staircase each
    stair = S.load("mc-altitude-staircase")
    assert stair["params"]["altitude_m"] == {"dist": "uniform", "lo": 23000.0, "hi": 36000.0}
    assert stair["commands"] == {"rule": "reachable-uniform", "n_commands": 5, "margin": 0.05,
                                 "margin_mode": "width", "segment_steps": [200] * 5}
    ds = S.load("double-step")
    assert ds["commands"]["values_N"] == [100.0, 110.0]
    assert ds["commands"]["segment_steps"] == [200, 800]
    sens = S.load("sensitivity")
    pts = S.sweep_points(sens)
    assert sens["cases"] == len(pts) == 20
    assert [v for k, v in pts if k == "lam"] == [0.99, 0.995, 0.999, 0.9995, 1.0]
    assert [v for k, v in pts if k == "R_theta"] == [1e0, 1e1, 1e2, 1e3, 1e4]
    assert [v for k, v in pts if k == "R_1"] == [1e-2, 1e-1, 1e0, 1e1, 1e2]
    assert [v for k, v in pts if k == "R_2"] == [1e-2, 1e-1, 1e0, 1e1, 1e2]
    nominal = {k: S.PARAMS[k][0] for k in ("lam", "R_theta", "R_1", "R_2", "sigma_v")}
    assert nominal == {"lam": 0.999, "R_theta": 1e2, "R_1": 1.0, "R_2": 1.0, "sigma_v": 1e-3}
    assert S.load("full-burn")["stop_at_burnout"] is True


def test_overrides_dotted_and_toml_literals():
    assert S.parse_set("steps=60") == ("steps", 60)
    assert S.parse_set("controller=pi") == ("controller", "pi")
    assert S.parse_set("commands.values_N=[90, 95.5]") == ("commands.values_N", [90, 95.5])
    assert S.parse_set('params.alpha={dist="fixed", value=4e-7}')[1] == {"dist": "fixed",
                                                                          "value": 4e-7}
    s = S.load("double-step", {"steps": 60, "commands.segment_steps": [20, 40],
                               "convergence.window": 10, "params.eta_c": 0.8})
    assert s["steps"] == 60 and s["commands"]["segment_steps"] == [20, 40]
    assert s["params"]["eta_c"] == {"dist": "fixed", "value": 0.8}
    # a fixed number promoted to a table by a dotted override
    s = S.load("step", {"params.alpha.dist": "normal", "params.alpha.mean": 4.4e-7,
                        "params.alpha.std": 0.0})
    assert s["params"]["alpha"] == {"dist": "normal", "mean": 4.4e-7, "std": 0.0}
    # equal split by default, and a changed spec changes the hash
    s = S.load("mc-altitude-staircase", {"steps": 60, "convergence.window": 10})
    assert s["commands"]["segment_steps"] == [12] * 5
    assert S.spec_hash(s) != S.spec_hash(S.load("mc-altitude-staircase"))


def test_keys_added_later_keep_older_specs_hash():
    """``group`` and ``controller_options`` appear in the resolved spec only where given, so a
    spec written before them resolves (and hashes) as it did; given, they are recorded."""
    mc = S.load("mc-alpha-eta")
    assert "controller_options" not in mc and "group" not in mc["params"]["alpha"]
    s = S.load("mc-alpha-eta", {"controller_options.noise_variance": False,
                                "controller_options.gain": "sda",
                                "params.alpha.group": 1})
    assert s["controller_options"] == {"noise_variance": False, "gain": "sda"}
    assert s["params"]["alpha"]["group"] == 1
    assert S.resolve(s) == s and S.spec_hash(s) != S.spec_hash(mc)
    rel = S.load("mc-altitude-thrust", {"commands.margin_mode": "relative"})
    assert rel["commands"]["margin_mode"] == "relative"


@pytest.mark.parametrize("overrides, field", [
    ({"bogus": 1}, "bogus"),
    ({"convergence.bogus": 1}, "convergence.bogus"),
    ({"params.alpha.bogus": 1, "params.alpha.dist": "normal", "params.alpha.mean": 4e-7,
      "params.alpha.std": 1e-8}, "params.alpha.bogus"),
    ({"params.beta": 1.0}, "params.beta"),
    ({"steps": "many"}, "steps"),
    ({"steps": 1.5}, "steps"),
    ({"cases": True}, "cases"),
    ({"dt_s": "fast"}, "dt_s"),
    ({"controller": "lqr"}, "controller"),
    ({"equilibrium": "ideal"}, "equilibrium"),
    ({"histories": "some"}, "histories"),
    ({"cases": 0}, "cases"),
    ({"steps": 0}, "steps"),
    ({"seed": -1}, "seed"),
    ({"chunk": 0}, "chunk"),
    ({"convergence.tol": 0.0}, "convergence.tol"),
    ({"convergence.window": 0}, "convergence.window"),
    ({"convergence.window": 2000}, "convergence.window"),
    ({"params.eta_c.dist": "normal", "params.eta_c.mean": 0.75, "params.eta_c.std": -0.1},
     "params.eta_c.std"),
    ({"params.altitude_m": 80000.0}, "params.altitude_m"),
    ({"params.altitude_m": {"dist": "uniform", "lo": 23e3, "hi": 80e3}}, "params.altitude_m.hi"),
    ({"params.altitude_m": {"dist": "uniform", "lo": 30e3, "hi": 20e3}}, "params.altitude_m.lo"),
    ({"params.sigma_v": -1e-3}, "params.sigma_v"),
    ({"params.lam": 1.5}, "params.lam"),
    ({"params.alpha": {"dist": "gamma"}}, "params.alpha.dist"),
    ({"params.alpha": {"dist": "normal", "mean": 4e-7}}, "params.alpha.std"),
    ({"commands.values_N": []}, "commands.values_N"),
    ({"commands.values_N": [100.0, -5.0]}, "commands.values_N[1]"),
    ({"commands.values_N": "100"}, "commands.values_N"),
    ({"commands.rule": "random"}, "commands.rule"),
    ({"commands.segment_steps": [10, 20]}, "commands.segment_steps"),
    ({"commands.n_commands": 5}, "commands.n_commands"),        # not a key of the fixed rule
    ({"mach": 8.0}, "mach"),
    ({"params.altitude_m": {"dist": "uniform", "lo": 23e3, "hi": 36e3, "group": 0}},
     "params.altitude_m.group"),
    ({"params.altitude_m": {"dist": "uniform", "lo": 23e3, "hi": 36e3, "group": 2.5}},
     "params.altitude_m.group"),
    ({"params.alpha": {"dist": "fixed", "value": 4e-7, "group": 5}}, "params.alpha.group"),
    ({"controller_options.gain": "dare"}, "controller_options.gain"),
    ({"controller_options.noise_variance": "yes"}, "controller_options.noise_variance"),
    ({"controller_options.sign_guard": True}, "controller_options.sign_guard"),
    ({"controller_options": 3}, "controller_options"),
    ({"dt_s": float("nan")}, "dt_s"),
])
def test_bad_specs_name_the_field(overrides, field):
    with pytest.raises(BadInput) as exc:
        S.load("step", overrides)
    assert exc.value.field == field
    assert field in str(exc.value) and "allowed" in str(exc.value)


def test_bad_sweep_and_bad_toml(tmp_path):
    with pytest.raises(BadInput) as exc:
        S.load("sensitivity", {"sweep.alpha": [1e-7]})
    assert exc.value.field == "sweep.alpha"
    with pytest.raises(BadInput) as exc:
        S.load("sensitivity", {"sweep.lam": [0.9, 1.2]})
    assert exc.value.field == "sweep.lam[1]"
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = = 3\n")
    with pytest.raises(BadInput):
        S.load(str(bad))
    with pytest.raises(BadInput) as exc:
        S.load("no-such-campaign")
    assert exc.value.field == "spec"


def test_spec_file_roundtrip(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('cases = 3\nsteps = 80\n[commands]\nvalues_N = [95.0]\n'
                 '[params.eta_c]\ndist = "truncnorm"\nmean = 0.75\nstd = 0.05\nlo = 0.6\n'
                 'hi = 0.9\n')
    s = S.load(str(p))
    assert s["name"] == "mine" and s["cases"] == 3 and s["commands"]["values_N"] == [95.0]
    assert s["params"]["eta_c"]["dist"] == "truncnorm"
    assert S.chunk_case_ids({**s, "chunk": 2}, 1) == range(2, 3)
    assert S.n_chunks({**s, "chunk": 2}) == 2


def test_api_keyword_overrides():
    from campaigns.api import resolve

    s = resolve("mc-alpha-eta", {"steps": 60, "convergence": {"window": 10},
                                 "params": {"altitude_m": 25e3,
                                            "eta_c": {"dist": "uniform", "lo": 0.7, "hi": 0.8}},
                                 "params.alpha.std": 0.0})
    assert s["steps"] == 60 and s["convergence"] == {"tol": 0.01, "window": 10}
    assert s["params"]["altitude_m"] == {"dist": "fixed", "value": 25e3}
    assert s["params"]["eta_c"] == {"dist": "uniform", "lo": 0.7, "hi": 0.8}   # replaced whole
    assert s["params"]["alpha"]["std"] == 0.0
    assert resolve(s) == s                                                      # a spec dict
    with pytest.raises(BadInput):
        resolve("step", {"params": {"altitude_m": 15e3}})                       # below 20 km
