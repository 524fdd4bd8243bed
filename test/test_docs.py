"""The documentation's own rules: a short README, a design document without dated sections,
an index that lists every document, a scripts/README.md that lists every script, and the
current figures written by their command (scripts/perf_report.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
DATED_HEADING = re.compile(r"^#+ .*\b\d{4}-\d{2}-\d{2}\b", re.MULTILINE)


def test_the_readme_is_short():
    lines = (REPO / "README.md").read_text().count("\n")
    assert lines <= 150, f"README.md has {lines} lines (at most 150: move detail into docs/)"


def test_the_design_document_is_short():
    lines = (DOCS / "design.md").read_text().count("\n")
    assert lines <= 600, f"docs/design.md has {lines} lines (at most 600)"


@pytest.mark.parametrize("path", sorted(DOCS.rglob("*.md")), ids=lambda p: str(p.relative_to(REPO)))
def test_no_document_has_a_dated_section(path):
    dated = DATED_HEADING.findall(path.read_text())
    assert not dated, f"{path.relative_to(REPO)}: dated headings {dated} (history goes to git " \
                      "and CHANGELOG.md; docs state what is true now)"


def test_the_docs_index_lists_every_document():
    index = (DOCS / "README.md").read_text()
    missing = [p.name for p in sorted(DOCS.glob("*.md"))
               if p.name != "README.md" and f"({p.name}" not in index]
    assert not missing, f"docs/README.md does not list {missing}"


def test_scripts_readme_lists_every_script_and_nothing_else():
    listed_text = (REPO / "scripts" / "README.md").read_text()
    present = {p.name for p in (REPO / "scripts").iterdir()
               if p.name != "README.md" and not p.name.startswith((".", "__"))}
    listed = set(re.findall(r"`([\w.-]+\.(?:py|sh|txt)|[\w-]+/)`", listed_text))
    listed = {name.rstrip("/") for name in listed}
    assert present - listed == set(), f"not in scripts/README.md: {sorted(present - listed)}"
    assert listed - present == set(), f"listed but absent: {sorted(listed - present)}"


def test_the_current_figures_have_their_markers():
    perf_report = (REPO / "scripts" / "perf_report.py").read_text()
    for doc in ("docs/performance.md", "README.md"):
        text = (REPO / doc).read_text()
        markers = re.findall(r"<!-- [^>]*perf_report[^>]* -->|<!-- end of [^>]* -->", text)
        assert len(markers) == 2, f"{doc}: the markers scripts/perf_report.py writes between"
        assert all(m in perf_report for m in markers), f"{doc}: markers unknown to perf_report"
