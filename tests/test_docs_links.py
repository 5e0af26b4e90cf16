"""Every relative link in README.md and docs/**/*.md points at a file or folder of the repository (anchors are not
checked): moving text between pages must not leave a link that a reader follows into nothing."""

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


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_resolve(page):
    assert missing_targets(page) == [], f"{page.relative_to(ROOT)} links to files that do not exist"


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
