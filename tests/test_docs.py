"""The documents a reader walks: every markdown link of README.md, DESIGN.md and docs/ lands (the file exists,
the anchor names one of its headings by GitHub's rule), no page of the results report passes 300 lines, and
the README stays a user's guide of at most 15,000 characters with both quick-start commands."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"```.*?```", flags=re.S)
QUICK_START = ("bash scripts/setup.sh && .venv/bin/openhype demo",
               "bash scripts/setup.sh && .venv/bin/python -m pytest")


def anchors(text: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to '-', repeats numbered -1, -2..."""
    seen: dict[str, int] = {}
    for heading in re.findall(r"^#{1,6} (.*)$", FENCE.sub("", text), flags=re.M):
        anchor = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        seen[anchor] = seen.get(anchor, 0) + 1
    return {f"{a}-{n}" if n else a for a, count in seen.items() for n in range(count)}


def broken_links(files: list[Path], root: Path = ROOT) -> list[str]:
    broken = []
    for path in files:
        for target in LINK.findall(FENCE.sub("", path.read_text())):
            if re.match(r"[a-z]+:", target):
                continue  # http(s), mailto: outside the repository
            name, _, anchor = target.partition("#")
            destination = (path.parent / name).resolve() if name else path
            if not destination.exists():
                broken.append(f"{path.relative_to(root)}: {target}: no such file")
            elif anchor and (destination.is_dir() or anchor not in anchors(destination.read_text())):
                broken.append(f"{path.relative_to(root)}: {target}: no heading #{anchor}")
    return broken


def documents() -> list[Path]:
    return [ROOT / "README.md", ROOT / "DESIGN.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_every_link_lands():
    assert broken_links(documents()) == []


def test_a_broken_link_and_a_missing_heading_are_caught(tmp_path):
    (tmp_path / "page.md").write_text("# A page\n\n## Its study, measured\n")
    good = "[a](page.md#its-study-measured) [b](page.md) [c](#here)\n\n# Here\n"
    bad = "[a](page.md#no-such) [b](gone.md)\n"
    (tmp_path / "good.md").write_text(good)
    (tmp_path / "bad.md").write_text(bad)
    assert broken_links([tmp_path / "good.md"], tmp_path) == []
    assert len(broken_links([tmp_path / "bad.md"], tmp_path)) == 2


def test_the_results_report_is_pages_a_reader_can_walk():
    lines = {path.name: len(path.read_text().splitlines()) for path in (ROOT / "docs" / "results").rglob("*.md")}
    assert {name: count for name, count in lines.items() if count > 300} == {}


def test_the_readme_is_a_users_guide_with_its_quick_start():
    text = (ROOT / "README.md").read_text()
    assert len(text.encode()) <= 15_000 and all(command in text for command in QUICK_START)
