"""The documentation stands on its own: every page of docs/, the README and the CHANGELOG.

A page names no ticket or brief, no "this machine" as the place a figure holds, no commit
hash as evidence, and no path outside the repository; its relative links and their anchors
resolve inside the repository.
"""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted([ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").rglob("*.md")])

FORBIDDEN = {
    "a ticket": re.compile(r"\b(?:issue|ticket|pull request|PR)\s*#?\s*\d+\b|\bthe (?:brief|issue|ticket)\b", re.I),
    "'this machine' as where a figure holds": re.compile(r"\bthis(?:\s+[\w-]+){0,2}\s+machine\b", re.I),
    # a hex word with a digit and a letter, not a float's mantissa (8.913563e-05)
    "a commit hash": re.compile(r"(?<![.\w])(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b(?![-+]\d)"),
    "a path outside the repository": re.compile(r"\.\./shared\b|(?<![\w.])/(?:work|tmp)/"),
}


def offences(text):
    """(kind, line number, matched text) of every forbidden phrase in ``text``."""
    found = []
    for kind, pattern in FORBIDDEN.items():
        for m in pattern.finditer(text):
            found.append((kind, text.count("\n", 0, m.start()) + 1, m.group(0)))
    return found


def _page_id(path):
    return str(path.relative_to(ROOT))


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_page_names_no_ticket_machine_hash_or_outside_path(page):
    found = offences(page.read_text())
    assert not found, "\n".join(f"{_page_id(page)}:{line}: {kind}: {text!r}" for kind, line, text in found)


@pytest.mark.parametrize("text, kind", [
    ("as issue 14 asked", "a ticket"), ("see ticket #3", "a ticket"), ("what the brief says", "a ticket"),
    ("Outcome against the issue", "a ticket"),
    ("on this machine", "'this machine' as where a figure holds"),
    ("this shared 2-core machine", "'this machine' as where a figure holds"),
    ("measured at 392f063", "a commit hash"), ("commit 6214a8f0c1d2e3f4a5b6c7d8e9f0a1b2c3d4e5f6", "a commit hash"),
    ("the paper at ../shared/seeds/x.txt", "a path outside the repository"),
    ("python -m quadmpc.cli reproduce --out /tmp/x", "a path outside the repository"),
    ("cd /work/main", "a path outside the repository"),
])
def test_the_check_finds_each_kind(text, kind):
    assert [k for k, _, _ in offences(text)] == [kind]


@pytest.mark.parametrize("text", [
    "DAQP 0.11.0, 2026-12-20, 1.5e-12 of omega_max", "a 2-core machine shared with other jobs",
    "doi:10.3390/drones7090557", "the decade", "facade", "src/quadmpc/data/rotorpy_crazyflie.toml",
    "Eq. (45), Table 5", "a known problem of RotorPy 3.0.0", "[8.913563e-05, 1.153592e-10]", "2.215386439413696e-05",
])
def test_the_check_passes_plain_text(text):
    assert offences(text) == []


LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading):
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path):
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", path.read_text(), re.M)}


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_relative_links_resolve_inside_the_repository(page):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue                       # https:, mailto:
        file, _, anchor = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        assert dest.is_relative_to(ROOT), f"{_page_id(page)}: {target} leaves the repository"
        assert dest.exists(), f"{_page_id(page)}: {target} does not exist"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{_page_id(page)}: {target}: no heading '{anchor}'"
