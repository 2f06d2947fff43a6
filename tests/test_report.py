"""``sfrj report DIR``: one self-contained HTML file (campaigns/results/report.py).

A tiny engine campaign is run once for the module; the report is parsed with the standard
library's html.parser: each expected figure is an embedded PNG, every number of the summary
table is ``results summary --json``'s, digit for digit, and the manifest's hashes are there.
"""

import base64
import json
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest
from conftest import cli, last_json

import campaigns
from campaigns import specs as S
from campaigns.api import load
from campaigns.core.atomic import TMP_PREFIX
from campaigns.execution.runner import resolve_chunk
from campaigns.results.report import flatten
from campaigns.results.store import Store

PNG = b"\x89PNG\r\n\x1a\n"
DATA_URI = "data:image/png;base64,"


class _Report(HTMLParser):
    """The parts of a report a test reads: figures (name -> src), cells (data-key -> [(value,
    text)]), manifest cells (name -> text), skip notes, and every URL-bearing attribute."""

    def __init__(self):
        super().__init__()
        self.figures, self.cells, self.manifest, self.skipped = {}, {}, {}, []
        self.urls, self.tags = [], set()
        self._figure = None
        self._open = None   # (kind, key, value, [text])

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.add(tag)
        for name in ("src", "href"):
            if name in a:
                self.urls.append((tag, a[name]))
        if tag == "figure":
            self._figure = a.get("data-figure")
        if tag == "img":
            self.figures[self._figure] = a["src"]
        if "data-skipped" in a:
            self.skipped.append(a["data-skipped"])
        if "data-key" in a:
            self._open = ("cell", a["data-key"], a["data-value"], [])
        elif "data-manifest" in a:
            self._open = ("manifest", a["data-manifest"], None, [])

    def handle_data(self, data):
        if self._open:
            self._open[3].append(data)

    def handle_endtag(self, tag):
        if self._open and tag in ("td", "pre"):
            kind, key, value, text = self._open
            if kind == "cell":
                self.cells.setdefault(key, []).append((value, "".join(text)))
            else:
                self.manifest[key] = "".join(text)
            self._open = None
        if tag == "figure":
            self._figure = None


def _parse(path) -> _Report:
    p = _Report()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "mc"
    campaigns.run("mc-alpha-eta", out=out, cases=8, steps=60, convergence={"window": 20},
                  progress=False)
    return out


@pytest.fixture(scope="module")
def report(run):
    r = cli("report", run, "--json")
    return run / "report.html", last_json(r.stdout)


def test_default_path_and_json(run, report):
    path, info = report
    assert info["report"] == str(path) and path.is_file()
    assert info["campaign"] == "mc-alpha-eta"
    assert info["figures"] == ["hist-settle_step", "hist-iae_rel_s", "hist-overshoot",
                               "hist-iae_N_s", "hist-actuator_travel_mm", "failure-map",
                               "convergence"]
    assert info["skipped"] == {}
    # written atomically: no temporary left beside it
    assert not [p.name for p in run.iterdir() if p.name.startswith(TMP_PREFIX)]


def test_every_figure_is_an_embedded_png(report):
    path, info = report
    p = _parse(path)
    assert set(p.figures) == set(info["figures"])
    for name, src in p.figures.items():
        assert src.startswith(DATA_URI), name
        assert base64.b64decode(src[len(DATA_URI):], validate=True).startswith(PNG), name


def test_self_contained(report):
    p = _parse(report[0])
    # the only URLs are the embedded images: no network, no external CSS or JS
    assert all(tag == "img" and url.startswith(DATA_URI) for tag, url in p.urls)
    assert not {"script", "link", "iframe"} & p.tags
    assert "http://" not in report[0].read_text() and "https://" not in report[0].read_text()


def test_summary_numbers_are_results_summary_json(run, report):
    summary = last_json(cli("results", "summary", run, "--json").stdout)
    p = _parse(report[0])
    leaves = flatten(summary)
    assert set(leaves) <= set(p.cells)
    for key, want in leaves.items():
        for value, text in p.cells[key]:
            assert json.loads(value) == want, key
            assert value == json.dumps(want), key          # every digit, as --json prints it
            if isinstance(want, float):
                assert text == repr(want), key
    # the rates table: the rate, its interval and the interval's kind, twice over
    for key in ("rate", "ci95.0", "ci95.1", "interval", "rate_feasible", "ci95_feasible.0",
                "ci95_feasible.1", "interval_feasible"):
        assert len(p.cells[key]) == 2, key


def test_manifest(run, report):
    m = json.loads((run / "manifest.json").read_text())
    p = _parse(report[0])
    assert p.manifest["spec_hash"] == m["spec_hash"]
    assert p.manifest["table_hash"] == m["table_hash"]
    assert p.manifest["git_revision"] == str(m["git_revision"])
    assert json.loads(p.manifest["spec"]) == m["spec"]
    text = report[0].read_text()
    for name, version in m["versions"].items():
        assert f"<th>{name}</th><td>{version}</td>" in text
    assert p.manifest["seed: seed"] == str(m["spec"]["seed"])


def test_out_elsewhere(run, tmp_path):
    out = tmp_path / "sub" / "r.html"
    r = cli("report", run, "--out", out)
    assert r.stdout.strip() == str(out)
    assert set(_parse(out).figures) >= {"failure-map", "convergence"}
    assert sorted(p.name for p in out.parent.iterdir()) == ["r.html"]


@pytest.mark.parametrize("args", [("nope",), ("{run}", "--out", "{tmp}/r.png")])
def test_bad_input_exits_2_with_one_line(run, tmp_path, args):
    args = [a.format(run=run, tmp=tmp_path) for a in args]
    if args[0] == "nope":
        args[0] = str(tmp_path / "nope")
    r = cli("report", *args, rc=2)
    assert r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and r.stderr.startswith("sfrj: error: ")
    assert "Traceback" not in r.stderr
    assert not list(tmp_path.glob("*.png"))


def test_fewer_than_two_random_inputs_skips_the_map(tmp_path):
    """A campaign with no random input (synthetic, no engine): the failure map is a note."""
    spec = resolve_chunk(S.load("step", {"steps": 20, "convergence.window": 4,
                                         "histories": "none"}),
                         tmp_path / "step")
    assert spec["cases"] == 1
    cases = pd.DataFrame({
        "case_id": np.array([0], np.int64), "controller": "dmac", "converged": [False],
        "status": ["not_converged"], "feasible": [True],
        "settle_step": np.array([-1], np.int64), "iae_rel_s": [0.5],
        "overshoot": [np.nan]})
    st = Store(tmp_path / "step")
    st.create(spec, None, "")
    st.write_chunk(0, cases)
    r = cli("report", st.root, "--json")
    info = last_json(r.stdout)
    assert "failure-map" in info["skipped"] and "fewer than 2 random inputs" in \
        info["skipped"]["failure-map"]
    # settle_step has no converged case, overshoot no finite value: notes, not figures
    assert info["figures"] == ["hist-iae_rel_s", "convergence"]
    p = _parse(st.root / "report.html")
    assert set(p.skipped) == {"failure-map", "hist-settle_step", "hist-overshoot"}
    assert set(p.figures) == {"hist-iae_rel_s", "convergence"}
    summary = load(st.root).summary()
    assert json.loads(p.cells["rate"][0][0]) == summary["rate"] == 0.0


def test_no_finished_chunk_yet(tmp_path):
    """A campaign created but with no chunk written: the summary and the manifest, notes for
    every figure."""
    spec = resolve_chunk(S.load("mc-alpha-eta", {"steps": 20, "cases": 4,
                                                 "convergence.window": 4}), tmp_path / "mc")
    st = Store(tmp_path / "mc")
    st.create(spec, None, "")
    info = last_json(cli("report", st.root, "--json").stdout)
    assert info["figures"] == []
    assert set(info["skipped"]) == {"histograms", "failure-map", "convergence"}
    p = _parse(st.root / "report.html")
    assert p.figures == {}
    assert p.cells["cases"][0] == ("0", "0") and p.cells["rate"][0] == ("null", "n/a")
    assert p.cells["complete"][0][0] == "false"
    assert p.manifest["spec_hash"] == st.read_manifest()["spec_hash"]
