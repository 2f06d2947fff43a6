"""``sfrj plant`` and ``sfrj envelope``: one operating point, and the reachable thrust range."""

from __future__ import annotations

import argparse

import numpy as np

from sfrj.physics import params as P

from ..model import jaxcache
from ..model.plant_inputs import EQUILIBRIA, check_plant_inputs, equilibrium_model
from ._output import emit_json

jaxcache.enable()  # the envelope kernels take seconds to compile: cached across processes

#: JSON keys of ``sfrj plant`` (docs/contracts.md §2) -> PlantOutput field
PLANT_KEYS = {
    "thrust_N": "thrust", "mdot_air_kg_s": "mdot_air", "mdot_f_kg_s": "mdot_f", "phi_G": "phi_G",
    "p_4_Pa": "p_4", "p_t4_Pa": "p_t4", "p_t2_Pa": "p_t2", "M_2": "M_2", "T_2_K": "T_2",
    "T_t2_K": "T_t2", "T_t4_K": "T_t4", "T_4_K": "T_4", "T_eq_K": "T_eq", "M_4": "M_4",
    "gamma_4": "gamma_4", "R_4": "R_4", "X_CO": "X_CO", "u_e_m_s": "u_e", "u_0_m_s": "u_0",
    "p_0_Pa": "p_0", "T_0_K": "T_0", "rho_0_kg_m3": "rho_0", "p_t0_Pa": "p_t0", "T_t0_K": "T_t0",
    "rdot_m_s": "rdot", "dp_t_friction_Pa": "dp_t_friction", "inlet_margin": "inlet_margin",
    "residual": "residual", "table_clamped": "clamped",
}


def _num(s: str):
    """Keep the raw text: validation (with the field name) happens in check_plant_inputs."""
    return s


def _plant_options(p: argparse.ArgumentParser, altitude_default=30.0):
    p.add_argument("--altitude-km", type=_num, default=altitude_default,
                   help="geometric altitude [km] (20-40; paper envelope 23-36)")
    p.add_argument("--mach", type=_num, default=P.MACH_0, help="flight Mach (2.5-3.8)")
    p.add_argument("--alpha", type=_num, default=P.ALPHA_NOMINAL,
                   help="regression coefficient (docs/physics.md §4)")
    p.add_argument("--eta-c", type=_num, default=P.ETA_C_NOMINAL,
                   help="combustion efficiency (0, 1]")
    p.add_argument("--equilibrium", default="table", choices=EQUILIBRIA,
                   help="tabulated surrogate (default) or direct Cantera")
    p.add_argument("--closure", default="choked", choices=("choked", "paper"),
                   help="pressure closure: choked throat (default) or the paper's feed-forward")
    p.add_argument("--nozzle-eff", default="velocity", choices=("velocity", "KE"))
    p.add_argument("--T-t0-K", type=_num, default=None,
                   help="override the freestream total temperature (the paper's 748.6 K)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def register(sub):
    p = sub.add_parser("plant", help="one quasi-static operating point")
    _plant_options(p)
    p.add_argument("--r0-mm", type=_num, default=None,
                   help="cowl radius [mm] (47.88-59.28) [nominal]; not with --step-response")
    p.add_argument("--r3-mm", type=_num, default=None,
                   help="fuel-port radius [mm] (59.2-68.6) [initial]; not with --step-response")
    s = p.add_argument_group("dynamic response (--step-response; docs/dynamics.md)")
    s.add_argument("--step-response", action="store_true",
                   help="thrust after a cowl step, with the effects below, next to the "
                        "quasi-static plant (starts at the nominal cowl, ignition)")
    s.add_argument("--step-mm", type=_num, default=None,
                   help="cowl closing step [mm] (u units; -5.7..5.7, negative opens) [1]")
    s.add_argument("--step-at", type=_num, default=None, help="step of the cowl step [20]")
    s.add_argument("--steps", type=_num, default=None, help="steps of 0.05 s [400]")
    s.add_argument("--tau-a-s", type=_num, default=None, help="actuator lag [s] (0-5)")
    s.add_argument("--rate-mm-s", type=_num, default=None, help="actuator rate limit [mm/s]")
    s.add_argument("--delay-steps", type=_num, default=None, help="actuator delay [steps]")
    s.add_argument("--k-e", type=_num, default=None, help="cowl effectiveness (0, 10]")
    s.add_argument("--kappa-m2-s", type=_num, default=None,
                   help="fuel thermal diffusivity [m^2/s]: turns the fuel lag on")
    s.add_argument("--beta", type=_num, default=None,
                   help="instant share of the regression [0, 1] (fuel lag) [0]")
    s.add_argument("--every", type=_num, default=None, help="table row every N steps [20]")
    s.add_argument("--plot", metavar="FILE.png", default=None, help="also draw the response")
    p.set_defaults(func=cmd_plant)

    e = sub.add_parser("envelope", help="reachable thrust range over the cowl travel and burn")
    _plant_options(e, altitude_default=None)
    e.set_defaults(func=cmd_envelope)


def _setup(args, **extra):
    v = check_plant_inputs(altitude_km=args.altitude_km if args.altitude_km is not None else 30.0,
                           mach=args.mach, alpha=args.alpha, eta_c=args.eta_c, **extra)
    T_t0 = np.nan
    if args.T_t0_K is not None:
        from ..core.errors import check_range

        T_t0 = check_range("--T-t0-K", args.T_t0_K, 300.0, 1500.0, "K")
    from sfrj.physics.params import PlantConfig, make_params

    pr = make_params(altitude=v["altitude_km"] * 1e3, mach=v["mach"], alpha=v["alpha"],
                     eta_c=v["eta_c"], T_t0_override=T_t0)
    cfg = PlantConfig(closure=args.closure, nozzle_eff=args.nozzle_eff)
    return v, pr, cfg, equilibrium_model(args.equilibrium)


#: the flags of ``--step-response`` (default: absent) and their defaults there
STEP_FLAGS = {"step_mm": 1.0, "step_at": 20, "steps": 400, "tau_a_s": None, "rate_mm_s": None,
              "delay_steps": None, "k_e": None, "kappa_m2_s": None, "beta": None, "every": 20,
              "plot": None}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def cmd_plant(args) -> int:
    from ..core.errors import BadInput

    if args.step_response:
        for name in ("r0_mm", "r3_mm"):  # the response starts at the nominal cowl, ignition
            if getattr(args, name) is not None:
                raise BadInput(_flag(name), getattr(args, name),
                               "absent with --step-response (it starts at the nominal cowl "
                               "and the initial port)")
        for name, default in STEP_FLAGS.items():
            if getattr(args, name) is None:
                setattr(args, name, default)
        return cmd_step_response(args)
    for name in STEP_FLAGS:
        if getattr(args, name) is not None:
            raise BadInput(_flag(name), getattr(args, name), "only with --step-response")
    r0 = P.R0_NOMINAL * 1e3 if args.r0_mm is None else args.r0_mm
    r3 = P.R3_INITIAL * 1e3 if args.r3_mm is None else args.r3_mm
    v, pr, cfg, eq = _setup(args, r0_mm=r0, r3_mm=r3)
    from sfrj.physics import plant

    out = plant.solve(pr, v["r0_mm"] * 1e-3, v["r3_mm"] * 1e-3, eq, cfg)
    res = {"altitude_km": v["altitude_km"], "mach": v["mach"], "r0_mm": v["r0_mm"],
           "r3_mm": v["r3_mm"], "alpha": v["alpha"], "eta_c": v["eta_c"],
           "equilibrium": args.equilibrium, "closure": args.closure}
    for key, name in PLANT_KEYS.items():
        x = np.asarray(getattr(out, name))
        res[key] = bool(x) if x.dtype == bool else float(x)
    if args.json:
        emit_json(res)
    else:
        for k, x in res.items():
            print(f"{k:>18s}  {x:.6g}" if isinstance(x, float) else f"{k:>18s}  {x}")
    return 0


def cmd_envelope(args) -> int:
    from sfrj.physics import plant
    from sfrj.physics.params import make_params

    altitudes = None if args.altitude_km is not None else np.arange(23.0, 36.5, 1.0)
    v, pr, cfg, eq = _setup(args)
    lo, hi = plant.envelope(pr, eq, cfg)
    res = {"altitude_km": v["altitude_km"], "thrust_min_N": float(lo), "thrust_max_N": float(hi),
           "equilibrium": args.equilibrium}
    if altitudes is not None:
        prs = make_params(altitude=altitudes * 1e3, mach=v["mach"], alpha=v["alpha"],
                          eta_c=v["eta_c"], T_t0_override=pr.T_t0_override)
        los, his = plant.envelope(prs, eq, cfg)
        res["table"] = [{"altitude_km": float(h), "thrust_min_N": float(a), "thrust_max_N": float(b)}
                        for h, a, b in zip(altitudes, np.asarray(los), np.asarray(his), strict=True)]
    if args.json:
        emit_json(res)
    else:
        rows = res.get("table", [res])
        print(f"{'altitude_km':>12s} {'thrust_min_N':>13s} {'thrust_max_N':>13s}")
        for r in rows:
            print(f"{r['altitude_km']:12.1f} {r['thrust_min_N']:13.1f} {r['thrust_max_N']:13.1f}")
    return 0


def cmd_step_response(args) -> int:
    """``sfrj plant --step-response``: the open-loop thrust response to a cowl step through the
    actuator and the fuel lag (:func:`sfrj.loop.open_loop`), next to the quasi-static plant."""
    from ..core.errors import BadInput, check_range

    v, pr, cfg, eq = _setup(args)
    n = int(check_range("--steps", args.steps, 2, 100000))
    at = int(check_range("--step-at", args.step_at, 0, n - 1))
    du = check_range("--step-mm", args.step_mm, P.U_MIN, P.U_MAX, "mm")
    every = int(check_range("--every", args.every, 1, n))
    for flag in ("steps", "step_at", "every", "delay_steps"):
        x = getattr(args, flag)
        if x is not None and float(x) != int(float(x)):
            raise BadInput(f"--{flag.replace('_', '-')}", x, "an integer")
    eff = {}
    if args.tau_a_s is not None:
        eff["tau_a"] = check_range("--tau-a-s", args.tau_a_s, 0.0, 5.0, "s")
    if args.rate_mm_s is not None:
        eff["rate"] = check_range("--rate-mm-s", args.rate_mm_s, 0.0, 1e9, "mm/s", lo_open=True)
    if args.k_e is not None:
        eff["k_e"] = check_range("--k-e", args.k_e, 0.0, 10.0, lo_open=True)
    delay = 0 if args.delay_steps is None else int(check_range("--delay-steps",
                                                               args.delay_steps, 0, 100))
    lag = args.kappa_m2_s is not None or args.beta is not None
    if args.kappa_m2_s is not None:
        eff["kappa"] = check_range("--kappa-m2-s", args.kappa_m2_s, 0.0, 1e-4, "m^2/s",
                                   lo_open=True)
    if args.beta is not None:
        eff["beta"] = check_range("--beta", args.beta, 0.0, 1.0)
    actuator = bool(set(eff) & {"tau_a", "rate", "k_e"}) or delay > 0

    from sfrj import loop
    from sfrj.physics.effects import EffectsConfig

    fxc = EffectsConfig(actuator=actuator, actuator_delay=delay, fuel_lag=lag)
    cases = loop.make_cases(command=np.zeros(n), altitude=float(pr.altitude),
                            mach=float(pr.mach), alpha=float(pr.alpha), eta_c=float(pr.eta_c),
                            effects=eff)
    u = np.zeros((1, n))
    u[:, at:] = du
    base = loop.LoopConfig(n_steps=n, plant=cfg)
    dyn = loop.open_loop(cases, u, loop.replace(base, effects=fxc), eq)
    qs = loop.open_loop(loop.replace(cases, effects=None), u, base, eq)
    t = np.arange(n) * base.dt
    res = {"altitude_km": v["altitude_km"], "mach": v["mach"], "step_mm": du, "step_at": at,
           "effects": {"actuator": actuator, "delay_steps": delay, "fuel_lag": lag, **eff},
           "t_s": t.tolist(), "u": u[0].tolist(),
           "r_0_mm": (np.asarray(dyn.r_0)[0] * 1e3).tolist(),
           "thrust_N": np.asarray(dyn.thrust)[0].tolist(),
           "thrust_quasi_static_N": np.asarray(qs.thrust)[0].tolist()}
    if args.plot:
        _plot_step(res, args.plot)
    if args.json:
        emit_json(res)
    else:
        print(f"{'t_s':>7s} {'u':>6s} {'r_0_mm':>8s} {'thrust_N':>9s} {'quasi-static_N':>15s}")
        for k in range(0, n, every):
            print(f"{t[k]:7.2f} {res['u'][k]:6.2f} {res['r_0_mm'][k]:8.3f} "
                  f"{res['thrust_N'][k]:9.3f} {res['thrust_quasi_static_N'][k]:15.3f}")
    return 0


def _plot_step(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.atomic import atomic_write_figure

    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    a1.plot(res["t_s"], res["thrust_quasi_static_N"], "--", label="quasi-static")
    a1.plot(res["t_s"], res["thrust_N"], label="with effects")
    a1.set_ylabel("thrust [N]")
    a1.legend()
    a2.plot(res["t_s"], res["r_0_mm"])
    a2.set_ylabel("applied r_0 [mm]")
    a2.set_xlabel("t [s]")
    fig.suptitle(f"cowl step {res['step_mm']:g} mm at {res['altitude_km']:g} km, "
                 f"M {res['mach']:g}")
    fig.tight_layout()
    atomic_write_figure(fig, path, dpi=100)
