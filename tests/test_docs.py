"""The documentation's section numbers, and every citation of them, resolve (style.md habit 10).

Pure file reading (no package import, well under a second):

- every ``docs/*.md`` keeps the section numbers of the spec it replaced (headings such as
  ``## 5. Acceptance test`` or ``### 5.4 Norm caps``, number first), so citations can be rewritten
  mechanically;
- every citation ``docs/<name>.md §N`` in the sources, tests, benchmarks, notebooks, README and the
  docs themselves names an existing doc and an existing section, for ``§10``, ``§5.4``, ranges
  (``§2–§6``, ``§5-6``, ``§5–6``: both ends) and lists (``§2, §5``, ``§2 and §9``); a bare ``§N``
  inside a doc (a cross-reference within it) is not checked;
- once :data:`CITATIONS_REWRITTEN` is True, no file names an old spec (the names in
  :data:`LEGACY` with ``.md``) unless it is part of a path (``docs/...``, ``shared/spec/...``).

Each failure lists ``file:line`` of every bad citation.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: False while the code still cites the old spec names: those citations are then checked against
#: the docs that replace them (:data:`LEGACY`), and the stale-name check is skipped. Set it to True
#: once every citation reads ``docs/<name>.md §N``: then only those count, and an old name fails.
CITATIONS_REWRITTEN = True

#: old spec name (without ``.md``) -> the doc (``docs/<doc>.md``) that replaces it
LEGACY = {"physics": "physics", "dmac": "controller", "product": "contracts"}

#: the section numbers each doc must keep: those of the spec it replaces (citable or not)
REQUIRED = {
    "physics": "0 1 2 3 3.1 3.2 3.3 3.4 4 5 6 6.1 6.2 7 8 9 9.1 9.2 9.3 9.4 9.5 10",
    "controller": "1 1.1 1.2 2 3 4 5 5.1 5.2 5.3 5.4 6 6.1 6.2 6.3 6.4 7 7.1 7.2 7.3 7.4 "
                  "8 8.1 8.2 8.3 8.4 8.5 8.6 8.7 8.8 8.9 9 10 11",
    "contracts": "1 2 3 4 5 6 7",
}

#: what is scanned for citations
SCAN_DIRS = ("sfrj", "surrogate", "campaigns", "tests", "benchmarks", "notebooks")
SUFFIXES = (".py", ".toml", ".ipynb", ".md")
SKIP_PARTS = {"__pycache__", ".ipynb_checkpoints"}

HEADING = re.compile(r"#{1,6}[ \t]+§?(\d+(?:\.\d+)*)\.?(?=[ \t]|$)")
FENCE = re.compile(r"[ \t]*(```|~~~)")
SEC = r"\d+(?:\.\d+)*"
#: between a doc name and its '§': up to 3 other characters (a space, backticks, a bracket) on
#: the same line, or a line break inside a comment ('# §5.3' on the next line)
GAP = r"(?:[^\w§\n]{0,3}|[^\w§\n]{0,2}\n[^\S\n]*(?:#|//|\*)?[^\S\n]*)"
DOC_CITE = re.compile(rf"docs/(?P<doc>[\w-]+)\.md{GAP}§(?P<sec>{SEC})")
_OLD = "|".join(LEGACY)
LEGACY_CITE = re.compile(rf"(?<![\w/.-])(?P<old>{_OLD})\.md{GAP}§(?P<sec>{SEC})")
#: a bare old spec name (not part of a path)
STALE = re.compile(rf"(?<![\w/.-])(?:{_OLD})\.md")
#: continuation of a citation: a range end ('–§6', '-6') or a list item (', §5', ' and §9')
MORE = re.compile(rf"[^\S\n]*(?:[–—-][^\S\n]*§?|(?:,|and|or|&)[^\S\n]*§)(?P<sec>{SEC})")


def _norm(sec: str) -> str:
    return sec.rstrip(".")


def doc_sections(path: Path) -> list[str]:
    """Section numbers of the headings of a markdown file, in order (fenced code skipped)."""
    out, fenced = [], False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if m:
            out.append(_norm(m.group(1)))
    return out


def all_docs() -> dict[str, set[str]]:
    return {p.stem: set(doc_sections(p)) for p in sorted(DOCS.glob("*.md"))}


def scanned_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
    for d in SCAN_DIRS:
        for p in sorted((ROOT / d).rglob("*")):
            if p.suffix in SUFFIXES and p.is_file() and not SKIP_PARTS & set(p.parts):
                files.append(p)
    me = Path(__file__).resolve()
    return [p for p in files if p.is_file() and p.resolve() != me]


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def citations(text: str, legacy: bool):
    """``(line, doc, [sections], cited text)`` of every citation in ``text``; ``legacy`` also
    reads the old spec names, mapped through :data:`LEGACY`."""
    patterns = [(DOC_CITE, lambda m: m.group("doc"))]
    if legacy:
        patterns.append((LEGACY_CITE, lambda m: LEGACY[m.group("old")]))
    for pattern, doc_of in patterns:
        for m in pattern.finditer(text):
            secs, pos = [_norm(m.group("sec"))], m.end()
            while (n := MORE.match(text, pos)) is not None:
                secs.append(_norm(n.group("sec")))
                pos = n.end()
            cited = " ".join(text[m.start():pos].split())
            yield _line(text, m.start()), doc_of(m), secs, cited


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def test_docs_keep_the_spec_numbering():
    problems = []
    for doc, required in REQUIRED.items():
        path = DOCS / f"{doc}.md"
        if not path.is_file():
            problems.append(f"{_rel(path)}: missing")
            continue
        found = doc_sections(path)
        dupes = sorted({s for s in found if found.count(s) > 1})
        missing = [s for s in required.split() if s not in found]
        if missing:
            problems.append(f"{_rel(path)}: no heading for §" + ", §".join(missing))
        if dupes:
            problems.append(f"{_rel(path)}: duplicate headings §" + ", §".join(dupes))
    assert not problems, "\n".join(problems)


def test_citations_resolve():
    docs = all_docs()
    bad, n = [], 0
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for line, doc, secs, cited in citations(text, legacy=not CITATIONS_REWRITTEN):
            n += 1
            if doc not in docs:
                bad.append(f"{_rel(path)}:{line}: {cited!r}: no file docs/{doc}.md")
                continue
            missing = [s for s in secs if s not in docs[doc]]
            if missing:
                bad.append(f"{_rel(path)}:{line}: {cited!r}: docs/{doc}.md has no §"
                           + ", §".join(missing))
    assert n > 0, "no citation found at all: the scanner is broken"
    assert not bad, f"{len(bad)} unresolved citation(s):\n" + "\n".join(bad)


def test_no_stale_spec_names():
    if not CITATIONS_REWRITTEN:
        pytest.skip("CITATIONS_REWRITTEN is False: the old spec names are still cited")
    bad = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in STALE.finditer(text):
            bad.append(f"{_rel(path)}:{_line(text, m.start())}: {m.group(0)} (cite docs/"
                       f"{LEGACY[m.group(0)[:-3]]}.md)")
    assert not bad, f"{len(bad)} stale spec name(s):\n" + "\n".join(bad)


#: an old spec name, spelled so that the citation rewrite leaves this file alone
OLD_PHYSICS = "phys" + "ics.md"


def test_scanner_reads_every_citation_form():
    """The citation forms used in the repository, parsed as intended."""
    text = ("see docs/controller.md §5.4; ``docs/controller.md`` §2–§6, docs/physics.md §5-6 and\n"
            "docs/physics.md §5–6, (docs/contracts.md §2, §5), docs/physics.md §2 and §9, "
            "docs/physics.md §10]. docs/physics.md §6.1 step 2, docs/controller.md §5.\n"
            "x = 1  # docs/controller.md\n    # §5.3: a comment continued\n"
            "shared/spec/dmac.md §4 is a path; " + OLD_PHYSICS + " §3 is not")
    got = [(doc, secs) for _, doc, secs, _ in citations(text, legacy=True)]
    assert got[:10] == [
        ("controller", ["5.4"]), ("controller", ["2", "6"]), ("physics", ["5", "6"]),
        ("physics", ["5", "6"]), ("contracts", ["2", "5"]), ("physics", ["2", "9"]),
        ("physics", ["10"]), ("physics", ["6.1"]), ("controller", ["5"]), ("controller", ["5.3"]),
    ]
    assert got[10:] == [("physics", ["3"])]  # the legacy name; the spec path is not a citation
    assert [m.group(0) for m in STALE.finditer(text)] == [OLD_PHYSICS]
