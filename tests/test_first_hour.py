"""A newcomer's first hour (issue 36): what the command line says when it is interrupted, asked
its version, given a bad flag value, a file for a directory, or an own-controller campaign to
resume; pluralization; what the README's commands leave at the repository root; the notebooks
extra. (The tuned file of an own controller run by ``campaign run``, and ``sfrj tune`` into an
existing ``--out``: tests/test_tune.py.)

Interrupts run ``campaign run`` as a subprocess (the process boundary is the point: the signal,
the exit code, stderr): its chunk writer is wrapped to pause after chunk 0 (a ``python -c``
prefix, as conftest's ``_FSIZE_CLI``), so the signal, sent from outside once chunk 0 is on disk,
always lands mid-run. The other commands' interrupts are in process: the top-level handler turns
a KeyboardInterrupt (or :class:`campaigns.cli.Terminated`) raised by the command into one line.
"""

from __future__ import annotations

import importlib.metadata
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from conftest import cli, sfrj

import campaigns.cli as climod
from campaigns.api import load
from campaigns.cli.table import DEFAULT_OUT

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--set", "steps=40", "--set", "convergence.window=10", "--no-progress"]

#: ``python -c``: campaign run whose chunk 0, once written, is followed by a long pause (the
#: window in which the test signals it); then the CLI as ``python -m campaigns.cli``. SIGINT is
#: given Python's default handler first, as a terminal's Ctrl-C finds it: a process started in
#: the background by a non-interactive shell (CI's runner, nohup ... &) inherits SIGINT ignored,
#: and Python then installs no KeyboardInterrupt handler
_PAUSED_CLI = ("import runpy, signal, time\n"
               "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
               "from campaigns.results.store import Store\n"
               "write = Store.write_chunk\n"
               "def paused(self, index, *a, **k):\n"
               "    write(self, index, *a, **k)\n"
               "    if index == 0:\n"
               "        time.sleep(120)\n"
               "Store.write_chunk = paused\n"
               "runpy.run_module('campaigns.cli', run_name='__main__', alter_sys=True)\n")


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- item 1: interrupts -----------------------------------------------------------------------
@pytest.mark.parametrize(("sig", "rc"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_run_is_one_line_and_resumes(env, tmp_path, sig, rc):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-c", _PAUSED_CLI, "campaign", "run", "step",
                          "--cases", "8", "--chunk", "2", *TINY, "--out", str(out)],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not (out / "cases" / "chunk-00000.parquet").exists():
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 300, "chunk 0 never appeared"
            time.sleep(0.05)
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == rc, stderr
    line = _one_line(stderr)
    assert line == (f"sfrj: interrupted after 1 of 4 chunks; resume with sfrj campaign resume "
                    f"{out}"), line
    assert not stdout.strip()
    sfrj(env, "campaign", "resume", str(out), "--no-progress")
    c = load(out)
    assert c.complete
    assert c.cases["case_id"].tolist() == list(range(8))          # every case, once
    if c.spec["histories"] == "all":
        h = c.histories()
        assert not h.duplicated(["case_id", "k"]).any() and len(h) == 8 * 40


def _raise(exc):
    def f(*args, **kwargs):
        raise exc
    return f


@pytest.mark.parametrize(("exc", "rc"), [(KeyboardInterrupt, 130), (climod.Terminated, 143)])
def test_tune_interrupted_is_one_line(monkeypatch, tmp_path, exc, rc):
    from campaigns.studies import tuner

    monkeypatch.setattr(tuner, "tune", _raise(exc()))
    out = tmp_path / "t"
    r = cli("tune", "mc-alpha-eta", "--controller", "pi-raw", "--out", out, rc=rc)
    assert _one_line(r.stderr) == (f"sfrj: interrupted: nothing written to {out} (sfrj tune "
                                   "writes its files when every method has finished); run the "
                                   "command again")


def test_reliability_interrupted_says_how_to_resume(monkeypatch, tmp_path):
    from campaigns.studies import reliability

    out = tmp_path / "rel"
    for i, complete in ((0, True), (1, True), (2, False)):  # two batches finished, one not
        d = out / "calls" / f"{i:04d}"
        d.mkdir(parents=True)
        (d / "manifest.json").write_text(f'{{"complete": {str(complete).lower()}}}')
    monkeypatch.setattr(reliability, "run_reliability", _raise(KeyboardInterrupt()))
    r = cli("reliability", "step", "--out", out, rc=130)
    assert _one_line(r.stderr) == (f"sfrj: interrupted after 2 finished batch campaigns in "
                                   f"{out / 'calls'}; run the same command with --out {out} "
                                   "again to resume")


def test_study_interrupted_says_how_to_continue(monkeypatch, tmp_path):
    from campaigns.studies import adaptation

    monkeypatch.setattr(adaptation, "run_study", _raise(KeyboardInterrupt()))
    out = tmp_path / "study"
    r = cli("study", "adaptation", "--out", out, "--draws", "2", "--steps", "60", rc=130)
    line = _one_line(r.stderr)
    assert line.startswith("sfrj: interrupted") and f"--out {out} again" in line


def test_the_sigterm_handler_is_put_back():
    """main() installs its SIGTERM handler for the command only (it may run inside a program
    of its own, as here)."""
    before = signal.getsignal(signal.SIGTERM)
    cli("campaign", "list")
    assert signal.getsignal(signal.SIGTERM) is before


# --- item 2: --version ------------------------------------------------------------------------
def test_version():
    r = cli("--version")
    assert r.stdout == f"sfrj {importlib.metadata.version('sfrj-mc')}\n"
    assert re.fullmatch(r"sfrj \d+\.\d+\.\d+\S*\n", r.stdout)


# --- item 3: error and help text --------------------------------------------------------------
@pytest.mark.parametrize(("argv", "line"), [
    (["campaign", "run", "step", "--min-rate", "2"],
     "sfrj: error: --min-rate: 2 is outside the allowed range [0, 1]"),
    (["campaign", "run", "step", "--jobs", "0"],
     "sfrj: error: --jobs: 0 is outside the allowed range [1, inf]"),
    (["campaign", "resume", "x", "--jobs", "two"],
     "sfrj: error: --jobs: 'two' is not an integer in [1, inf]"),
    (["results", "summary", "x", "--min-rate", "nan"],
     "sfrj: error: --min-rate: nan is outside the allowed range [0, 1]"),
])
def test_a_bad_flag_value_names_the_flag_and_its_range(argv, line):
    assert _one_line(cli(*argv, rc=2).stderr) == line


def test_tune_help_lists_the_presets_and_every_objective_term():
    from campaigns.cli import tune as tune_cli
    from campaigns.studies.tuner import TERMS

    r = cli("tune", "--help")
    text = " ".join(r.stdout.split())
    assert "%(" not in text and "pi-raw" in text
    assert tune_cli.TERMS == TERMS
    assert "terms " + ", ".join(TERMS) + " " in text


def test_resume_of_a_file_names_the_path(tmp_path):
    f = tmp_path / "afile"
    f.write_text("not a campaign")
    line = _one_line(cli("campaign", "resume", f, rc=2).stderr)
    assert line.startswith(f"sfrj: error: {f}: is a file, not a directory") and "Errno" not in line
    line = _one_line(cli("campaign", "status", f, rc=2).stderr)
    assert "is a file, not a directory" in line


def test_resume_of_an_own_controller_campaign_names_the_flag(tmp_path):
    """The stored spec names a module:NAME (or a controller file whose base is one) that this
    process did not load: resume names the flag that loads it, and imports nothing."""
    ref = "never_imported_mod:CTRL"
    own = tmp_path / "own"
    own.mkdir()
    (own / "manifest.json").write_text(f'{{"spec": {{"name": "x", "controller": "{ref}"}}}}')
    f = tmp_path / "tuned.toml"
    f.write_text(f'format = 1\nbase = "{ref}"\n')
    tuned = tmp_path / "tuned"
    tuned.mkdir()
    (tuned / "manifest.json").write_text(f'{{"spec": {{"name": "x", "controller": "{f}"}}}}')
    for d in (own, tuned):
        line = _one_line(cli("campaign", "resume", d, rc=2).stderr)
        assert f"pass --controller {ref} to sfrj campaign resume" in line, line
        assert "start a new campaign" not in line
    assert "never_imported_mod" not in sys.modules


@pytest.fixture(scope="module")
def one_case(tmp_path_factory):
    """``campaign run step --cases 1 --histories none`` in process, its stderr kept."""
    out = tmp_path_factory.mktemp("one") / "run"
    r = cli("campaign", "run", "step", "--cases", "1", "--histories", "none", "--set",
            "steps=40", "--set", "convergence.window=10", "--out", out)
    return out, r


def test_one_case_is_one_case(one_case):
    from campaigns.core import counted

    assert [counted(n, "case") for n in (0, 1, 2)] == ["0 cases", "1 case", "2 cases"]
    assert counted(1, "batch", "batches") == "1 batch" and counted(3, "batch", "batches") == \
        "3 batches"
    out, r = one_case
    assert "1 case in chunks of 1" in r.stderr and "1 cases" not in r.stderr + r.stdout
    st = cli("campaign", "status", out)
    assert "1 of 1 case\n" in st.stdout, st.stdout


def test_sql_over_histories_that_were_not_kept(one_case):
    out, _ = one_case
    line = _one_line(cli("results", "sql", out, "SELECT count(*) FROM histories", rc=2).stderr)
    assert "this campaign kept no histories" in line and "--histories all" in line
    assert "does not exist" not in line
    cli("results", "sql", out, "SELECT count(*) AS n FROM cases")


def _readme_root_outputs() -> set[str]:
    """The files the README's commands write at the repository root: ``--out FILE`` without a
    folder, and ``sfrj table build`` without ``--out`` (its default, table.npz)."""
    text = (ROOT / "README.md").read_text()
    out = set()
    for m in re.finditer(r"^```(console|sh)\n(.*?)^```", text, re.S | re.M):
        for line in m.group(2).splitlines():
            line = line.removeprefix("$ ")
            if not line.startswith("sfrj "):
                continue
            for f in re.findall(r"--out\s+(\S+)", line):
                if "/" not in f and "." in f:
                    out.add(f)
            if line.startswith("sfrj table build") and "--out" not in line:
                out.add(DEFAULT_OUT)
    return out


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_what_the_readme_writes_at_the_root_is_ignored():
    files = _readme_root_outputs()
    assert {"table.npz", "mc.png", "tiny.npz"} <= files
    for f in sorted(files):
        p = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "-q", f])
        assert p.returncode == 0, f"{f} (written at the root by the README) is not ignored"
    for tracked in ("docs/figures/overview.png", "surrogate/data/default_table.npz",
                    "campaigns/results/reader.py"):
        p = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "-q", tracked])
        assert p.returncode == 1, f"{tracked} is ignored"


# --- item 4: the notebooks extra --------------------------------------------------------------
def test_the_notebooks_extra_and_make_notebooks():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extra = {re.split(r"[<>=\[ ]", r)[0] for r in project["optional-dependencies"]["notebooks"]}
    assert {"ipykernel", "nbclient", "matplotlib"} <= extra
    assert extra & {"jupyterlab", "notebook"}
    make = (ROOT / "Makefile").read_text()
    assert re.search(r"^notebooks:", make, re.M) and '".[notebooks]"' in make
    readme = (ROOT / "README.md").read_text()
    assert "make notebooks" in readme
