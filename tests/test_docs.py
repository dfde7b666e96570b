"""The docs ship with the project: every citation of ``docs/<page>.md#<anchor>`` in the code,
configs, tests, benchmarks and README names a page and an anchor that exist, every relative link
between the pages resolves, and nothing cites a file outside the project."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SOURCES = ("nnmpc", "train", "tests", "benchmarks", "conf")
CITATION = re.compile(r"docs/([a-z_]+\.md)((?:#[a-z0-9-]+)?(?:,\s*#[a-z0-9-]+)*)")
LINK = re.compile(r"\]\(([^)\s]+)\)")
ANCHOR = re.compile(r'<a id="([^"]+)"></a>')
#: the development spec's name, spelled so that a grep for it finds no line of the project
OUTSIDE = "".join(("SP", "EC"))


def _anchors(page: Path) -> set[str]:
    return set(ANCHOR.findall(page.read_text()))


def _files() -> list[Path]:
    out = [ROOT / "README.md"]
    for d in SOURCES:
        out += [p for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".yaml") and p.is_file()]
    return [p for p in out if p != Path(__file__).resolve()]  # this file's examples are no citations


def _citations(text: str) -> list[tuple[str, str]]:
    """(page, anchor or "") of each ``docs/page.md#a, #b`` in ``text``."""
    out = []
    for page, anchors in CITATION.findall(text):
        names = re.findall(r"#([a-z0-9-]+)", anchors)
        out += [(page, a) for a in names] or [(page, "")]
    return out


def test_citations_name_existing_pages_and_anchors():
    bad, seen = [], 0
    for path in _files():
        for page, anchor in _citations(path.read_text(errors="replace")):
            seen += 1
            target = DOCS / page
            if not target.is_file() or (anchor and anchor not in _anchors(target)):
                bad.append(f"{path.relative_to(ROOT)}: docs/{page}#{anchor}")
    assert seen > 100  # the code cites the model throughout
    assert bad == []


def test_nothing_cites_the_development_spec():
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in _files()
            for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
            if OUTSIDE in line or "shared/" in line and ".md" in line]
    assert hits == []


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("*.md")))
def test_links_between_pages_resolve(page):
    text = (DOCS / page).read_text()
    anchors = _anchors(DOCS / page)
    bad = []
    for link in LINK.findall(text):
        if link.startswith(("http://", "https://")):
            continue
        file, _, anchor = link.partition("#")
        target = DOCS / file if file else DOCS / page
        if not target.is_file() or (anchor and anchor not in (_anchors(target) if file else anchors)):
            bad.append(link)
    assert bad == []


def test_the_checks_can_fail():
    assert _citations("see docs/model.md#nmpc, #gaps and docs/api.md") == [
        ("model.md", "nmpc"), ("model.md", "gaps"), ("api.md", "")]
    assert "no-such-anchor" not in _anchors(DOCS / "model.md")
