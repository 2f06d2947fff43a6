"""The results commands read, never write (docs/studies.md §7).

One tiny real campaign (mc-alpha-eta, 6 cases x 40 steps, two chunks of 3, histories kept) is run
once by ``sfrj`` in a subprocess. Every statement that would write a file, read a file other than
the campaign's own chunks, load code or change the settings is refused by ``sfrj results sql``,
``sfrj results query --where`` and ``Campaign.sql`` (exit 2, one line naming the field; BadInput
in Python), and no file appears or changes anywhere the test can see (the working directory, the
campaign folder, the folder of the outside files). The legitimate queries (SELECT over ``cases``
and ``histories``, aggregates, joins, subqueries over them, ``--where``) return the rows that
pandas computes from ``Campaign.cases`` / ``Campaign.histories()`` (pyarrow's reading of the same
files: the slow twin of the DuckDB-over-Arrow path).
"""

import json

import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import last_json, main_rc, sfrj

from campaigns.api import load
from campaigns.core.errors import BadInput
from campaigns.results.reader import _dataset

N, STEPS = 6, 40


@pytest.fixture(scope="module")
def camp(env, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "mc"
    sfrj(env, "campaign", "run", "mc-alpha-eta", "--cases", str(N), "--set", f"steps={STEPS}",
         "--set", "convergence.window=10", "--chunk", "3", "--out", str(out), "--no-progress")
    return out


@pytest.fixture
def world(camp, tmp_path, monkeypatch):
    """A fresh working directory holding two outside files (a CSV and a Parquet naming case 0),
    and ``unchanged()``: no file was added, removed or modified there or in the campaign."""
    monkeypatch.chdir(tmp_path)
    pd.DataFrame({"case_id": [0]}).to_csv(tmp_path / "outside.csv", index=False)
    pd.DataFrame({"case_id": [0]}).to_parquet(tmp_path / "outside.parquet")

    def snapshot():
        return {str(p): (p.stat().st_size, p.stat().st_mtime_ns)
                for root in (tmp_path, camp) for p in sorted(root.rglob("*"))}

    before = snapshot()

    def unchanged():
        after = snapshot()
        assert after == before, sorted(set(after.items()) ^ set(before.items()))
        return True

    return {"dir": camp, "cwd": tmp_path, "unchanged": unchanged}


def _refused_sql(camp, cwd):
    """Statements ``results sql`` / ``Campaign.sql`` must refuse, each with the kind of refusal
    (``statement``: not a SELECT; ``file``: a SELECT that reaches for a file)."""
    own = camp / "cases" / "chunk-00000.parquet"
    return [
        ("statement", "COPY (SELECT 1) TO 'out.csv'"),
        ("statement", "COPY cases TO 'out.parquet' (FORMAT parquet)"),
        # the campaign's own file, overwritten in place: what an allowed_paths setting would let
        # through (DuckDB 2.0.1 writes an allowed path with USE_TMP_FILE false)
        ("statement", f"COPY (SELECT 42 AS a) TO '{own}' (FORMAT parquet, USE_TMP_FILE false)"),
        ("statement", "EXPORT DATABASE 'exported'"),
        ("statement", "ATTACH 'other.duckdb' AS other"),
        ("statement", "INSTALL httpfs"),
        ("statement", "LOAD httpfs"),
        ("statement", "SET enable_external_access = true"),
        ("statement", "RESET enable_external_access"),
        ("statement", "SET lock_configuration = false"),
        ("statement", "CREATE TABLE kept AS SELECT * FROM cases"),
        ("statement", "PRAGMA enable_profiling"),
        ("statement", "SELECT count(*) FROM cases; COPY (SELECT 1) TO 'out.csv'"),
        ("statement", ""),
        ("file", f"SELECT * FROM read_csv('{cwd / 'outside.csv'}')"),
        ("file", "SELECT * FROM read_csv_auto('outside.csv')"),
        ("file", f"SELECT * FROM read_parquet('{cwd / 'outside.parquet'}')"),
        ("file", "SELECT * FROM 'outside.csv'"),
        ("file", f"SELECT * FROM read_parquet('{own}')"),     # only through the tables
        ("file", f"SELECT * FROM glob('{camp}/*')"),
        ("file", "SELECT * FROM read_text('/etc/hostname')"),
        ("file", "SELECT * FROM read_json('https://example.com/x.json')"),
        ("file", "SELECT c.* FROM cases c JOIN read_csv('outside.csv') o USING (case_id)"),
    ]


REFUSED_WHERE = [
    "case_id IN (SELECT case_id FROM read_csv('outside.csv'))",
    "case_id IN (SELECT case_id FROM read_parquet('outside.parquet'))",
    "case_id IN (SELECT 0 FROM glob('*'))",
    "1=1; COPY (SELECT 1) TO 'out.csv'; SELECT 1 WHERE 1",
    "1=1; SET enable_external_access = true; SELECT 1 WHERE 1",
    "1=1; CREATE TABLE kept AS SELECT 1; SELECT 1 WHERE 1",
    "1=1; SELECT 1 WHERE 1",
]


def _one_line_error(capsys, field):
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert lines[0].startswith(f"sfrj: error: invalid {field}=") and "allowed" in lines[0]
    return lines[0]


def test_sql_refuses_and_writes_nothing(world, capsys):
    camp, cwd = world["dir"], world["cwd"]
    for why, query in _refused_sql(camp, cwd):
        assert main_rc(["results", "sql", str(camp), query, "--json"]) == 2, query
        line = _one_line_error(capsys, "query")
        assert ("SELECT statements" in line) if why == "statement" else (
            "Permission Error" in line), line
    assert world["unchanged"]()
    assert not any((cwd / name).exists() for name in
                   ("out.csv", "out.parquet", "exported", "other.duckdb"))


def test_where_refuses_and_writes_nothing(world, capsys):
    camp = world["dir"]
    for where in REFUSED_WHERE:
        assert main_rc(["results", "query", str(camp), "--where", where]) == 2, where
        line = _one_line_error(capsys, "--where")
        assert where in line and "SQL boolean expression over case columns" in line
    assert world["unchanged"]()


def test_refusal_exit_2_from_the_real_command(world, env):
    """As a user runs it: a subprocess, exit 2, one line on stderr, no file."""
    camp = world["dir"]
    for args in (["sql", str(camp), "COPY (SELECT 1) TO 'out.csv'"],
                 ["query", str(camp), "--where",
                  "case_id IN (SELECT case_id FROM read_csv('outside.csv'))"]):
        p = sfrj(env, "results", *args, rc=2)
        assert p.stdout == "" and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert "allowed" in p.stderr and "Traceback" not in p.stderr
    assert world["unchanged"]()


def test_python_sql_refuses_the_same(world):
    c = load(world["dir"])
    for _, query in _refused_sql(world["dir"], world["cwd"]):
        with pytest.raises(BadInput, match="allowed SELECT statements") as err:
            c.sql(query)
        assert err.value.field == "query" and err.value.value == query
    assert world["unchanged"]()


def test_connect_has_no_file_access_and_a_locked_configuration(world):
    """``Campaign.connect()`` returns a plain DuckDB connection; DuckDB itself refuses files and
    setting changes on it (no statement filter there)."""
    import tempfile

    con = load(world["dir"]).connect()
    try:
        got = con.execute("SELECT current_setting('enable_external_access'), "
                          "current_setting('lock_configuration'), "
                          "current_setting('temp_directory')").fetchone()
        assert got[:2] == (False, True) and got[2].startswith(tempfile.gettempdir())
        assert con.execute("SELECT count(*) FROM histories").fetchone() == (N * STEPS,)
        own = world["dir"] / "cases" / "chunk-00000.parquet"
        for query in ("COPY cases TO 'out.csv'", "EXPORT DATABASE 'exported'",
                      f"COPY (SELECT 42 AS a) TO '{own}' (FORMAT parquet, USE_TMP_FILE false)",
                      "ATTACH 'other.duckdb'", "INSTALL httpfs",
                      "SELECT * FROM read_csv('outside.csv')",
                      f"SELECT * FROM read_parquet('{world['dir']}/cases/chunk-00000.parquet')"):
            with pytest.raises(duckdb.PermissionException):
                con.execute(query)
        for query in ("SET enable_external_access = true", "RESET enable_external_access",
                      "SET lock_configuration = false", "SET temp_directory = '.'"):
            with pytest.raises(duckdb.InvalidInputException, match="locked"):
                con.execute(query)
        # an in-memory table is allowed on a connection and dies with it: nothing on disk
        con.execute("CREATE TABLE scratch AS SELECT * FROM cases")
    finally:
        con.close()
    assert world["unchanged"]()


def test_select_over_cases_matches_pandas(world):
    c = load(world["dir"])
    cases = c.cases
    # same files, two readers (DuckDB over Arrow datasets vs pyarrow -> pandas): bit-identical
    pd.testing.assert_frame_equal(c.sql("SELECT * FROM cases ORDER BY case_id"), cases,
                                  check_exact=True)
    got = c.sql("SELECT status, count(*) AS n, avg(eta_c) AS eta_mean, max(alpha) AS alpha_max "
                "FROM cases GROUP BY status ORDER BY status")
    ref = (cases.groupby("status").agg(n=("case_id", "size"), eta_mean=("eta_c", "mean"),
                                       alpha_max=("alpha", "max")).reset_index())
    assert got["status"].tolist() == ref["status"].tolist()
    assert got["n"].tolist() == ref["n"].tolist()
    assert got["alpha_max"].tolist() == ref["alpha_max"].tolist()        # max: exact
    # a mean of <= 6 numbers in another summation order: a few ulp
    np.testing.assert_allclose(got["eta_mean"], ref["eta_mean"], rtol=1e-14, atol=0)
    # DESCRIBE, SUMMARIZE and a PIVOT with an IN list are SELECTs
    assert c.sql("DESCRIBE cases")["column_name"].tolist() == list(cases.columns)
    assert len(c.sql("SUMMARIZE cases")) == len(cases.columns)
    piv = c.sql("PIVOT cases ON status IN ('converged', 'not_converged') USING count(*)")
    assert int(piv["converged"].sum()) == int(cases["converged"].sum())


def test_join_cases_histories_matches_pandas(world):
    """The notebooks' queries: a join with GROUP BY ALL, a late-window error per case."""
    c = load(world["dir"])
    cases, hist = c.cases, c.histories()
    late = c.sql(f"""
        SELECT h.case_id, max(abs(h.thrust_N - h.command_N)) AS late_err_N,
               any_value(c.status) AS status
        FROM histories h JOIN cases c USING (case_id)
        WHERE h.k >= {STEPS - 10}
        GROUP BY h.case_id ORDER BY h.case_id""")
    h = hist[hist["k"] >= STEPS - 10]
    ref = (h.assign(err=(h["thrust_N"] - h["command_N"]).abs()).groupby("case_id")["err"].max())
    assert late["case_id"].tolist() == list(range(N))
    assert late["late_err_N"].tolist() == ref.tolist()                  # max of |a-b|: exact
    assert late["status"].tolist() == cases["status"].tolist()
    split = c.sql("""
        SELECT h.thrust_N < h.command_N AS below, c.status, count(*) AS n
        FROM cases c JOIN histories h USING (case_id) WHERE h.k = 0
        GROUP BY ALL ORDER BY ALL""")
    assert int(split["n"].sum()) == N
    k0 = hist[hist["k"] == 0]
    assert int(split.loc[split["below"], "n"].sum()) == int((k0.thrust_N < k0.command_N).sum())


def test_cli_query_and_sql_rows_match_pandas(world, capsys):
    camp = world["dir"]
    c = load(camp)
    cases, hist = c.cases, c.histories()
    cut = float(cases["eta_c"].median())
    assert main_rc(["results", "query", str(camp), "--where",
                    f"status = 'converged' AND eta_c > {cut!r}", "--columns", "case_id,eta_c",
                    "--json"]) == 0
    q = last_json(capsys.readouterr().out)
    ref = cases[(cases["status"] == "converged") & (cases["eta_c"] > cut)]
    assert q["count"] == len(ref) > 0
    assert [r["case_id"] for r in q["rows"]] == ref["case_id"].tolist()
    # --json keeps every digit (Python's shortest round-trip repr): bitwise the stored values
    assert [r["eta_c"] for r in q["rows"]] == ref["eta_c"].tolist()
    assert main_rc(["results", "query", str(camp), "--columns", "case_id,alpha,margin",
                    "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip())
    assert [r["alpha"] for r in rows] == cases["alpha"].tolist()
    assert [r["margin"] for r in rows] == cases["margin"].tolist()
    # --json with --format is refused (one would be ignored), exit 2 naming --format
    assert main_rc(["results", "query", str(camp), "--json", "--format", "csv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--format" in err[0]
    # a subquery over the campaign's own tables is a legitimate --where
    k_last = hist[hist["k"] == STEPS - 1]
    top = float(k_last["thrust_N"].median())
    assert main_rc(["results", "query", str(camp), "--where",
                    f"case_id IN (SELECT case_id FROM histories WHERE k = {STEPS - 1} "
                    f"AND thrust_N > {top!r})", "--columns", "case_id", "--format", "csv"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[1:] == [str(i) for i in sorted(k_last.loc[k_last.thrust_N > top, "case_id"])]
    assert main_rc(["results", "sql", str(camp),
                    "WITH m AS (SELECT case_id, max(u) AS u_max FROM histories GROUP BY 1) "
                    "SELECT case_id, u_max FROM m JOIN cases USING (case_id) ORDER BY case_id",
                    "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip())["rows"]
    assert [r["case_id"] for r in rows] == list(range(N))
    assert [r["u_max"] for r in rows] == hist.groupby("case_id")["u"].max().tolist()
    assert world["unchanged"]()


def test_dataset_unifies_chunk_schemas(tmp_path):
    """A column all null in one chunk (pandas writes it as Arrow null) takes the type of the
    others, in either file order; DuckDB's read_parquet over the same list fails on it."""
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    pq.write_table(pa.Table.from_pandas(pd.DataFrame({"case_id": [0], "v": [None]}),
                                        preserve_index=False), a)
    pq.write_table(pa.Table.from_pandas(pd.DataFrame({"case_id": [1], "v": [2.5]}),
                                        preserve_index=False), b)
    for files in ([a, b], [b, a]):
        con = duckdb.connect(config={"enable_external_access": False})
        con.register("t", _dataset([str(f) for f in files]))
        df = con.execute("SELECT * FROM t ORDER BY case_id").df()
        con.close()
        assert df["case_id"].tolist() == [0, 1] and np.isnan(df["v"][0]) and df["v"][1] == 2.5
    with pytest.raises(duckdb.ConversionException):
        duckdb.connect().execute(f"SELECT * FROM read_parquet(['{a}', '{b}'])").df()
