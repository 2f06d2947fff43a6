"""The results store: atomic files, chunk integrity, load/sql on a synthetic campaign."""

import json
import os

import numpy as np
import pandas as pd
import pytest

from campaigns import specs as S
from campaigns.api import load
from campaigns.core.atomic import atomic_write_bytes, atomic_write_json
from campaigns.results.store import Store, StoreError


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path):
    p = tmp_path / "f.json"
    atomic_write_json(p, {"a": 1})
    assert json.loads(p.read_text()) == {"a": 1}

    class Boom(Exception):
        pass

    def bad_write(fh):
        fh.write(b'{"a": 2, "half')
        raise Boom

    from campaigns.core.atomic import atomic_write as _atomic

    with pytest.raises(Boom):
        _atomic(p, bad_write)
    assert json.loads(p.read_text()) == {"a": 1}          # old content intact
    assert os.listdir(tmp_path) == ["f.json"]             # no temporary left
    atomic_write_bytes(p, b"xyz")
    assert p.read_bytes() == b"xyz"


def _spec(**over):
    return S.load("mc-alpha-eta", {"cases": 5, "chunk": 2, "steps": 60, **over})


def _chunk_frames(spec, i):
    steps = spec["steps"]
    ids = list(S.chunk_case_ids(spec, i))
    cases = pd.DataFrame({"case_id": np.array(ids, np.int64), "converged": [True] * len(ids),
                          "status": ["converged"] * len(ids), "feasible": [True] * len(ids),
                          "settle_step": np.zeros(len(ids), np.int64),
                          "commands_N": [[100.0]] * len(ids), "alpha": [4.4e-7] * len(ids)})
    hist = pd.DataFrame({"case_id": np.repeat(ids, steps).astype(np.int64),
                         "k": np.tile(np.arange(steps), len(ids)),
                         "thrust_N": np.linspace(90, 100, steps * len(ids))})
    return cases, hist


def _make(tmp_path, spec, chunks):
    st = Store(tmp_path / "camp")
    st.create(spec, "tablehash", S.convergence_text(spec))
    for i in chunks:
        st.write_chunk(i, *_chunk_frames(spec, i))
    return st


def test_chunk_integrity_and_scan(tmp_path):
    spec = _spec()
    st = _make(tmp_path, spec, [0, 1, 2])
    assert st.scan(spec) == ([0, 1, 2], {})
    # a truncated case file
    p = st.chunk_path("cases", 1)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    # a history file holding other cases
    _, hist = _chunk_frames(spec, 0)
    hist["case_id"] += 1
    hist.to_parquet(st.chunk_path("histories", 2))
    done, bad = st.scan(spec)
    assert done == [0] and set(bad) == {1, 2}
    assert "unreadable" in bad[1] and "other case ids" in bad[2]
    with pytest.raises(StoreError) as exc:
        load(st.root)
    assert "chunk-00001" in str(exc.value) and "resume" in str(exc.value)


def test_missing_or_short_histories_make_a_chunk_bad(tmp_path):
    spec = _spec()
    st = _make(tmp_path, spec, [0, 1])
    st.chunk_path("histories", 0).unlink()
    _, hist = _chunk_frames(spec, 1)
    hist.iloc[:-1].to_parquet(st.chunk_path("histories", 1))
    done, bad = st.scan(spec)
    assert done == [] and bad[0] == "missing" and "rows" in bad[1]


def test_load_cases_histories_sql(tmp_path):
    spec = _spec()
    st = _make(tmp_path, spec, [2, 0, 1])
    c = load(st.root)
    assert c.complete and c.cases["case_id"].tolist() == [0, 1, 2, 3, 4]
    h = c.histories([1, 4])
    assert sorted(set(h["case_id"])) == [1, 4] and len(h) == 2 * 60
    assert len(c.histories()) == 5 * 60
    df = c.sql("SELECT count(*) AS n FROM cases WHERE converged")
    assert df["n"].iloc[0] == 5
    df = c.sql("SELECT case_id, max(thrust_N) AS m FROM histories GROUP BY 1 ORDER BY 1")
    assert df["case_id"].tolist() == [0, 1, 2, 3, 4]
    s = c.summary()
    assert s["cases"] == 5 and s["rate"] == 1.0 and s["complete"] is True


def test_partial_campaign_loads_incomplete(tmp_path):
    spec = _spec()
    st = _make(tmp_path, spec, [0])
    c = load(st.root)
    assert not c.complete and len(c.cases) == 2 and c.summary()["complete"] is False


def test_create_refuses_a_foreign_directory(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError):
        Store(tmp_path / "x").create(_spec(), None, "")
    with pytest.raises(StoreError):
        load(tmp_path / "x")


def test_one_writer_at_a_time(tmp_path):
    st = Store(tmp_path / "locked")
    with st.lock():
        with pytest.raises(StoreError) as exc:
            with Store(tmp_path / "locked").lock():
                pass
        assert "another run" in str(exc.value)
        st.create(_spec(), None, "")          # the lock file does not make the dir foreign
    with st.lock():                           # released
        pass
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError):
        with Store(tmp_path / "file").lock():
            pass
