"""Every relative link of README.md, CHANGELOG.md and docs/*.md leads somewhere: the file exists and, where the
link names a section (`#...`), the file has that heading (GitHub's anchor of it) or an `<a id="...">`."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from _support.paths import REPO_ROOT

DOCS = [REPO_ROOT / "README.md", REPO_ROOT / "CHANGELOG.md", *sorted((REPO_ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\((?!https?:|mailto:)([^)\s#]*)(?:#([^)\s]+))?\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)
CODE = re.compile(r"`[^`\n]+`")  # inline code: `Literal[int](-1)` is no link


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation but `-` and `_` dropped, spaces to `-`."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(doc: Path) -> set[str]:
    text = FENCE.sub("", doc.read_text(encoding="utf-8"))
    found: set[str] = set(re.findall(r'<a id="([^"]+)"', text))
    seen: dict[str, int] = {}
    for heading in re.findall(r"^#{1,6} (.+)$", text, re.M):
        slug = github_anchor(heading)
        found.add(slug if slug not in seen else f"{slug}-{seen[slug]}")  # a repeated heading gets -1, -2, ...
        seen[slug] = seen.get(slug, 0) + 1
    return found


def test_the_anchor_rule_matches_githubs() -> None:
    assert github_anchor("The map as a table (`--map-layout table`)") == "the-map-as-a-table---map-layout-table"
    assert github_anchor("This machine's limits, and the ground-truth read") == (
        "this-machines-limits-and-the-ground-truth-read")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_relative_link_resolves(doc: Path) -> None:
    text = CODE.sub("", FENCE.sub("", doc.read_text(encoding="utf-8")))
    broken = []
    for target, fragment in LINK.findall(text):
        path = (doc.parent / target).resolve() if target else doc
        if not path.exists():
            broken.append(f"{target}: no such file")
        elif fragment and path.suffix == ".md" and fragment not in anchors(path):
            broken.append(f"{target}#{fragment}: no such section")
    assert not broken, f"{doc.relative_to(REPO_ROOT)}: " + "; ".join(broken)
