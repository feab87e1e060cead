"""Every ``docs/<name>.md §N`` cited in code, tests, benchmarks and notebooks names a section that exists there."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("vprfuse", "datasets", "integrity", "fusion", "tests", "benchmarks", "notebooks")
DOC = re.compile(r"docs/([\w-]+)\.md")
# §6.4, §6.4–6.5, §3-§5, § 2; roman numerals (the paper's own "§IV") are not citations of docs/
SECTION = re.compile(r"§\s*(\d+(?:\.\d+)*)(?:\s*[–-]\s*§?\s*(\d+(?:\.\d+)*))?")
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s", re.MULTILINE)


def _text(path: Path) -> str:
    if path.suffix == ".ipynb":
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
        return "\n".join("".join(c["source"]) for c in cells)
    return path.read_text(encoding="utf-8")


def _sources() -> list[Path]:
    """The files scanned: Python and notebooks, except this file (its examples are not citations)."""
    files = [p for top in SOURCES for p in (ROOT / top).rglob("*") if p.suffix in (".py", ".ipynb")]
    return sorted(p for p in files if ".ipynb_checkpoints" not in p.parts and p != Path(__file__).resolve())


def citations(text: str) -> list[tuple[str | None, str]]:
    """``(doc name or None, section)`` for every ``§N`` in ``text``; a bare ``§N`` belongs to the doc named last."""
    events = [(m.start(), "doc", m.group(1)) for m in DOC.finditer(text)]
    events += [(m.start(), "sec", m) for m in SECTION.finditer(text)]
    out: list[tuple[str | None, str]] = []
    doc = None
    for _, kind, value in sorted(events, key=lambda e: e[0]):
        if kind == "doc":
            doc = value
        else:
            out += [(doc, g) for g in value.groups() if g]
    return out


def sections(doc: str) -> set[str]:
    return set(HEADING.findall((ROOT / "docs" / f"{doc}.md").read_text(encoding="utf-8")))


def test_the_parser_reads_every_citation_form() -> None:
    text = "see docs/paper.md §6.4–6.5 and §3-§5; ``docs/libraries.md`` §2.4 (§IV is the paper's)"
    assert citations(text) == [("paper", "6.4"), ("paper", "6.5"), ("paper", "3"), ("paper", "5"), ("libraries", "2.4")]
    assert citations("§2 before any doc") == [(None, "2")]
    assert {"1", "1.3", "11.7"} <= sections("paper") and "3.3" in sections("libraries")


def test_every_docs_citation_names_an_existing_section() -> None:
    known: dict[str, set[str]] = {}
    bad = []
    n = 0
    for path in _sources():
        for doc, sec in citations(_text(path)):
            rel = path.relative_to(ROOT)
            if doc is None:
                bad.append(f"{rel}: §{sec} without a docs/<name>.md before it")
                continue
            if doc not in known:
                if not (ROOT / "docs" / f"{doc}.md").is_file():
                    bad.append(f"{rel}: docs/{doc}.md does not exist")
                    known[doc] = set()
                    continue
                known[doc] = sections(doc)
            n += 1
            if sec not in known[doc]:
                bad.append(f"{rel}: docs/{doc}.md has no section {sec}")
    assert not bad, "\n".join(bad)
    assert n >= 50  # the scan found the citations (about 80 when written)


@pytest.mark.parametrize("name", ["reference-implementation", "library-facts", "shared/spec/"])
def test_nothing_cites_the_notes_outside_the_repository(name: str) -> None:
    # ../shared/spec/reference_examples.json is data the tests read (and skip without); the notes are not cited
    hits = [
        str(p.relative_to(ROOT))
        for p in _sources()
        if name
        in _text(p).replace("shared/spec/reference_examples.json", "").replace('"spec" / "reference_examples', "")
    ]
    assert not hits, f"{name!r} cited in {hits}; cite docs/paper.md or docs/libraries.md instead"


def test_architecture_names_only_functions_that_exist() -> None:
    """docs/architecture.md follows settings through the code as `file.py` `function`: each must still be there."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    pairs = re.findall(r"`((?:[\w-]+/)+[\w-]+\.py)` `(\w+)`", text)
    assert len(pairs) > 15, pairs
    missing = []
    for rel, name in pairs:
        src = (ROOT / rel).read_text() if (ROOT / rel).exists() else ""
        if not re.search(rf"^\s*(?:def|class) {name}\b|^{name}\s*[:=]", src, re.M):
            missing.append(f"{rel} {name}")
    assert not missing, missing
