"""Every relative link in README.md and docs/**/*.md points at a file or folder of the repository, and a link's
#anchor into a markdown page names one of its headings (GitHub's anchors, ``fixture_bench.cards.markdown_anchors``,
which also checks a card's ``[negative_control]`` page): moving or renaming text must not leave a link that a reader
follows into nothing."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# [text](target) outside code; a target with a scheme (http:, mailto:) or a bare #anchor is not a file
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def relative_links(page: Path) -> list[str]:
    text = INLINE_CODE.sub("", FENCE.sub("", page.read_text(encoding="utf-8")))
    targets = [m.group(1) for m in LINK.finditer(text)]
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def missing_targets(page: Path) -> list[str]:
    return [t for t in relative_links(page) if not (page.parent / t.split("#", 1)[0]).exists()]


def missing_anchors(page: Path) -> list[str]:
    """Links (a bare ``#anchor`` too) whose anchor no heading of their markdown page has."""
    from fixture_bench.cards import markdown_anchors

    text = INLINE_CODE.sub("", FENCE.sub("", page.read_text(encoding="utf-8")))
    out = []
    for t in (m.group(1) for m in LINK.finditer(text)):
        target, _, anchor = t.partition("#")
        if not anchor or re.match(r"^[a-z][a-z0-9+.-]*:", t):
            continue
        path = page.parent / target if target else page
        if path.suffix == ".md" and path.is_file() and anchor not in markdown_anchors(path.read_text(encoding="utf-8")):
            out.append(t)
    return out


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_resolve(page):
    assert missing_targets(page) == [], f"{page.relative_to(ROOT)} links to files that do not exist"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_anchors_resolve(page):
    assert missing_anchors(page) == [], f"{page.relative_to(ROOT)} links to headings that do not exist"


@pytest.mark.parametrize(
    "text, missing",
    [
        ("# Part one\n[a](#part-one) [b](other.md#part-two)", []),
        ("# Part one\n[a](#part-1)", ["#part-1"]),
        ("[a](other.md#part-three)", ["other.md#part-three"]),
        ("[a](https://example.org/x.md#nowhere) [b](data.json#x) `[c](#in-code)`", []),
    ],
    ids=["existing", "missing-on-the-same-page", "missing-on-another-page", "url-non-markdown-code"],
)
def test_the_anchor_checker_finds_what_it_should(tmp_path, text, missing):
    (tmp_path / "other.md").write_text("# Other\n## Part two\n")
    (tmp_path / "data.json").write_text("{}")
    page = tmp_path / "page.md"
    page.write_text(text)
    assert missing_anchors(page) == missing


def test_readme_links_into_docs():
    # the landing page is short because the rest lives in docs/: it must lead there
    assert any(t.startswith("docs/") for t in relative_links(ROOT / "README.md"))


@pytest.mark.parametrize(
    "text, missing",
    [
        ("[a](nowhere.md)", ["nowhere.md"]),
        ("[a](nowhere.md#part)", ["nowhere.md#part"]),
        ("[a](README.md#part) [b](#anchor) [c](https://example.org/x)", []),
        ("`[a](in_code.md)`", []),
        ("```\n[a](in_fence.md)\n```\n", []),
        ("![img](missing.png)", []),
    ],
    ids=["missing-file", "missing-file-with-anchor", "existing-anchor-url", "inline-code", "fenced-code", "image"],
)
def test_the_checker_finds_what_it_should(tmp_path, text, missing):
    (tmp_path / "README.md").write_text("x")
    page = tmp_path / "page.md"
    page.write_text(text)
    assert missing_targets(page) == missing
