"""The paper-vs-model table (campaigns/studies/paper.py): its failure table counts right, and its
small-size analogue, regenerated from runs of the current code, equals docs/paper-small.md (so
the table cannot go stale silently: a change that moves a number fails here until the document
is regenerated with ``python -m campaigns.studies.paper --size small``)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from campaigns import specs as S
from campaigns.execution import engine
from campaigns.studies import paper
from sfrj import loop

ROOT = Path(__file__).resolve().parents[1]


def test_dmac_paper_reads_sigma_v_as_a_variance_and_options_override_it():
    """dmac-paper: the paper's v ~ N(0, sigma_v I) (a variance) and the SDA-30 reference gain;
    ``controller_options`` switch either back; at k = 0 (K = 0) u is the excitation alone, so
    the two readings differ by exactly sqrt(sigma_v) / sigma_v there."""
    assert loop.PRESETS["dmac-paper"].noise_variance and loop.PRESETS["dmac-paper"].gain == "sda"
    assert not loop.PRESETS["dmac"].noise_variance and loop.PRESETS["dmac"].gain == "hewer"
    base = S.load("step", {"steps": 20, "convergence.window": 5})
    assert engine.loop_config(base, "dmac-paper").controller == loop.PRESETS["dmac-paper"]
    std = S.load("step", {"steps": 20, "convergence.window": 5,
                          "controller_options.noise_variance": False,
                          "controller_options.gain": "hewer"})
    cfg = engine.loop_config(std, "dmac-paper").controller
    assert cfg.noise_variance is False and cfg.gain == "hewer" and not cfg.sign_guard
    assert engine.loop_config(std, "pi").controller == loop.PRESETS["pi"]   # DMAC options only
    from surrogate import default_table

    cases = loop.make_cases(command=np.full(20, 100.0), case_id=np.arange(3))
    u = [np.asarray(loop.simulate(cases, engine.loop_config(s, "dmac-paper"),
                                  default_table())[0].u) for s in (base, std)]
    np.testing.assert_allclose(u[0][:, 0] / u[1][:, 0], np.sqrt(1e-3) / 1e-3, rtol=1e-12)


def test_readme_carries_the_generated_table():
    """The "Paper vs model" table of docs/results.md §2 (the README's results moved there) is
    the one generated in docs/paper.md."""
    doc = (ROOT / "docs" / "paper.md").read_text()
    i = doc.index("### Paper vs model")
    table = doc[doc.index("| result |", i):doc.index("\n\n", doc.index("| result |", i))]
    assert table.count("\n") == 7                       # header, rule, six results
    assert table in (ROOT / "docs" / "results.md").read_text()


def test_failure_table_counts_by_altitude_and_level():
    seg = pd.DataFrame({
        "altitude_km": [23.5, 23.5, 24.0, 35.0, 35.9, 30.0],
        "level": [0.5, 0.1, 0.55, 0.5, 0.95, 0.0],
        "command_N": [210.0, 190.0, 205.0, 55.0, 60.0, 90.0],
        "ok": [False, True, False, True, False, True],
    })
    t = paper.failure_table(seg, "level")
    assert t.loc["23.0–25.6 km", "0.4–0.6"] == "2/2"
    assert t.loc["23.0–25.6 km", "0–0.2"] == "0/1"
    assert t.loc["33.4–36.0 km", "0.4–0.6"] == "0/1"
    assert t.loc["33.4–36.0 km", "0.8–1"] == "1/1"
    assert t.loc["28.2–30.8 km", "0–0.2"] == "0/1"        # level 0 is in the first bin
    assert t.loc["25.6–28.2 km", "0.4–0.6"] == "·"        # no case there
    n = pd.DataFrame(paper.failure_table(seg, "thrust"))
    assert n.loc["23.0–25.6 km", "200–400 N"] == "2/2"
    assert n.loc["33.4–36.0 km", "50–100 N"] == "1/2"


def test_plan_commands_are_cli_lines():
    runs = {r.key: r for r in paper.plan("full")}
    assert runs["mc-altitude-thrust/pi"].cli() == "sfrj campaign run mc-altitude-thrust " \
                                                  "--controller pi"
    assert runs["mc-alpha-eta/dmac-paper-std"].cli().endswith(
        "--set controller_options.noise_variance=false")
    small = {r.key: r for r in paper.plan("small")}
    assert "--set cases=20" in small["mc-altitude-thrust/dmac"].cli("small")


@pytest.mark.slow
def test_small_table_is_current(tmp_path):
    res = paper.run_all(tmp_path / "runs", "small")
    text = paper.render(paper.build(res, "small"), "small")
    (tmp_path / "paper-small.md").write_text(text)
    # every result of the paper has its row, with a number for every controller
    for label in ("Fig. 3 step", "Fig. 4 double step", "Fig. 5 sensitivity", "Fig. 6 / MC1",
                  "Fig. 7 / MC2", "mc-altitude-staircase"):
        assert label in text
    s = res["mc-altitude-thrust/dmac-paper"].summary()
    assert f"{s['converged']}/{s['cases']} = " in text
    assert text == (ROOT / "docs" / "paper-small.md").read_text(), (
        "docs/paper-small.md is stale: regenerate it with `python -m campaigns.studies.paper --size "
        f"small --out DIR --markdown docs/paper-small.md` (new text in {tmp_path})")
