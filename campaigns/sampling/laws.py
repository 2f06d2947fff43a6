"""A campaign's random laws and streams: every sampled quantity of case ``i`` draws from its own
generator ``default_rng(SeedSequence([seed, i, stream]))``, with a fixed stream number per
quantity (:data:`STREAMS`) (each resolved law as a frozen ``scipy.stats`` distribution is
:func:`campaigns.specs.frozen`).
"""

from __future__ import annotations

import numpy as np

#: fixed stream number of every random quantity (never renumber: it would change old campaigns)
STREAMS = {"alpha": 1, "eta_c": 2, "altitude_m": 3, "lam": 4, "R_theta": 5, "R_1": 6, "R_2": 7,
           "sigma_v": 8, "commands": 100,
           # plant effects (sampled only when their effect is on: spec.active_effect_params)
           "altitude_end_m": 9, "mach_end": 10, "tau_a_s": 11, "rate_mm_s": 12, "k_e": 13,
           "kappa_m2_s": 14, "beta": 15, "noise_p_t4": 16, "noise_X_CO": 17, "noise_thrust": 18,
           "tau_p_t4_s": 19, "tau_X_CO_s": 20, "tau_thrust_s": 21, "fault_step": 22,
           "fault_ke": 23, "fault_throat": 24, "model_alpha": 25, "model_eta_c": 26}


def case_rng(seed: int, case_id: int, stream: int) -> np.random.Generator:
    """The generator of one random quantity of one case (depends on its arguments only)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(case_id), int(stream)]))


def direct_draw(dist: dict):
    """One draw of the normal and uniform laws as scipy's frozen ``rvs`` computes it (its
    ``_rvs`` times ``scale`` plus ``loc``, the same numbers, tests/test_campaign_sampling.py)
    without its per-call argument checks (~3/4 of a draw's time: 10^6 cases draw 2 x 10^6);
    None for the other laws (scipy's ``rvs``) and for constant ones (:func:`frozen`)."""
    if dist["dist"] == "normal" and dist["std"] != 0:
        loc, scale = float(dist["mean"]), float(dist["std"])
        return lambda rng: rng.standard_normal() * scale + loc
    if dist["dist"] == "uniform" and dist["hi"] != dist["lo"]:
        loc, scale = float(dist["lo"]), float(dist["hi"] - dist["lo"])
        return lambda rng: rng.uniform(0.0, 1.0) * scale + loc
    return None


def constant_value(dist: dict) -> float:
    """The one value of a constant law (fixed, zero spread, an empty interval or one value)."""
    if dist["dist"] == "choice":
        return dist["values"][0]
    return dist.get("value", dist.get("mean", dist.get("median", dist.get("lo"))))

