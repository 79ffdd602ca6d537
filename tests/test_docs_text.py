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


CODE = sorted(p for folder in ("src", "tests", "benchmarks", "examples") for p in (ROOT / folder).rglob("*")
              if p.is_file() and p.suffix in {".py", ".md", ".toml", ".h", ".c", ".txt"}
              and "__pycache__" not in p.parts and p != Path(__file__).resolve())
"""Files that may point into the design notes (this one's examples of wrong pointers are not pointers)."""
POINTER = re.compile(r"""docs/design/(?P<page>[\w-]+)\.md,?\s*(?P<q>\\?["'])(?P<name>[\w`][^"'\\]{0,160}?)(?P=q)""")


def _plain(text):
    """A heading or a pointer's name as compared: no link syntax, no backticks, one space between
    words (a name may break across lines of a comment), no leading section number, lower case."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"\s*\n\s*#?\s*", " ", text)
    text = re.sub(r"\s+", " ", text.replace("`", "")).strip().lower()
    return re.sub(r"^\d+(?:\.\d+)*\.?\s+", "", text)


def _design_headings(page):
    """Every heading of docs/design/PAGE.md as compared, each also without its trailing parenthetical."""
    text = re.sub(r"```.*?```", "", (ROOT / "docs" / "design" / f"{page}.md").read_text(), flags=re.S)
    names = set()
    for h in re.findall(r"^#{1,6}\s+(.+?)\s*$", text, re.M):
        names |= {_plain(h), _plain(re.sub(r"\s*\((?:[^()]|\([^()]*\))*\)$", "", h))}
    return names


def pointer_errors(text):
    """What is wrong with each pointer into the design notes in ``text``: a page that does not
    exist, a heading that page does not have, or a section of the former single file."""
    errors = [f"{m.group(0)!r}: docs/design.md is the index; point at the page"
              for m in re.finditer(r"docs/design\.md\b[^\n]{0,40}", text)]
    for m in POINTER.finditer(text):
        page, name = m.group("page"), m.group("name")
        if not (ROOT / "docs" / "design" / f"{page}.md").exists():
            errors.append(f"{m.group(0)!r}: no page docs/design/{page}.md")
        elif _plain(name) not in _design_headings(page):
            errors.append(f"{m.group(0)!r}: docs/design/{page}.md has no heading {name!r}")
    return errors


@pytest.mark.parametrize("path", CODE, ids=_page_id)
def test_code_pointers_name_a_design_page_and_one_of_its_headings(path):
    errors = pointer_errors(path.read_text())
    assert not errors, "\n".join(f"{_page_id(path)}: {e}" for e in errors)


@pytest.mark.parametrize("text, found", [
    ('see docs/design.md "Motor lag"', "the index"),
    ('(docs/design/allocation-and-motors.md "Motor lead")', "has no heading"),
    ('(docs/design/allocation.md "Motor lag")', "no page"),
])
def test_the_pointer_check_finds_each_kind(text, found):
    errors = pointer_errors(text)
    assert len(errors) == 1 and found in errors[0], errors


@pytest.mark.parametrize("text", [
    'docs/design/allocation-and-motors.md "Motor lag"',           # the heading without "(k_m = 10 1/s)"
    'docs/design/allocation-and-motors.md "Motor lag (k_m = 10 1/s)"',
    'docs/design/air.md "Measured in the new world"',             # "## 5. Measured in the new world"
    'docs/design/simulation-loops.md "One controller\n    interface, one compiled path"',
    'docs/design/status-against-the-paper.md "`robust`: the paper\'s tables, campaigns, RotorPy"',
    "docs/design/indi.md gives the reading",
])
def test_the_pointer_check_passes_a_real_heading(text):
    assert pointer_errors(text) == []
