"""The documentation site builds from docs/ with warnings as errors, and the design notes read as
documentation, not as a notebook (docs/design/documentation-site.md)."""
import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
DOCS_TOOLS = ("sphinx", "myst_parser", "numpydoc", "sphinx_gallery", "furo")
GENERATED = ("_build", "_gallery_src", "examples", "sg_execution_times.rst")
"""What a build writes into docs/ (not copied into the test's build)."""


def _missing_docs_tools():
    return [m for m in DOCS_TOOLS if importlib.util.find_spec(m) is None]


def _build(tmp_path):
    """Build a copy of docs/ into tmp_path with warnings as errors; the examples are shown, not run
    (running them is tests/test_examples.py's, and .ci/run builds the site with them run)."""
    src = tmp_path / "docs"
    shutil.copytree(DOCS, src, ignore=shutil.ignore_patterns(*GENERATED))
    # pages that other work adds without editing an index: the site must pick them up by itself
    (src / "design" / "zz-added-note.md").write_text("# An added note\n\nSee [Linear MPC](mpc.md).\n")
    (src / "guide").mkdir(exist_ok=True)
    (src / "guide" / "zz-added-page.md").write_text("# An added page\n\nText.\n")
    env = dict(os.environ, QUADMPC_DOCS_REPO=str(REPO), QUADMPC_DOCS_EXAMPLES="none",
               PYTHONPATH=os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(src),
           str(tmp_path / "html"), "-d", str(tmp_path / "doctrees")]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    return proc, tmp_path / "html"


@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
@pytest.mark.skipif(bool(_missing_docs_tools()),
                    reason=f"the docs extra is not installed (pip install -e '.[docs]'): missing {_missing_docs_tools()}")
def test_the_site_builds_with_warnings_as_errors_and_holds_every_part(tmp_path):
    proc, html = _build(tmp_path)
    assert proc.returncode == 0, f"sphinx-build -W failed:\n{proc.stdout}\n{proc.stderr}"
    design = (html / "design.html").read_text()
    for page in [*sorted((DOCS / "design").glob("*.md")), Path("zz-added-note.md")]:   # every note, listed or not
        assert (html / "design" / f"{page.stem}.html").exists(), page.name
        assert design.count(f'href="design/{page.stem}.html"') >= 1, page.name
    guide = (html / "guide.html").read_text()
    for page in [*sorted((DOCS / "guide").glob("*.md")), Path("zz-added-page.md")]:    # every guide page
        assert (html / "guide" / f"{page.stem}.html").exists(), page.name
        assert f'href="guide/{page.stem}.html"' in guide, page.name
    for example in sorted((REPO / "examples").glob("[!_]*.py")):    # every example in the gallery
        assert (html / "examples" / f"{example.stem}.html").exists(), example.name
    sim = (html / "api" / "quadmpc.sim.html").read_text()           # the reference comes from docstrings
    assert 'id="quadmpc.sim.simulate"' in sim and "Parameters" in sim


NOTEBOOK_WORDS = {
    "a ticket number": r"\bissue\s*#?\d+",
    "a ticket": r"\bthe issue\b|\bOutcome against the issue\b",
    "a brief": r"\bthe brief\b",
    "the machine as the place a figure holds": r"\bthis (\S+ ){0,2}machine\b",
    "a commit hash": r"(?<![.\w])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b(?![-+]\d)",  # not 2.15e-05
    "a path outside the repository": r"/work/|\.\./shared|/tmp/",
}


def _design_notes():
    return [DOCS / "design.md", *sorted((DOCS / "design").glob("*.md"))]


def _notebook_words(text):
    return [(what, m.group(0)) for what, pat in NOTEBOOK_WORDS.items()
            for m in re.finditer(pat, text, flags=re.IGNORECASE)]


def test_the_notebook_word_check_finds_each_kind():
    for sample in ("as issue 14 asked", "Outcome against the issue", "the brief's rule", "on this 2-core machine",
                   "at commit 945baaf", "see ../shared/seeds/x.txt", "the paper at /work/shared/x"):
        assert _notebook_words(sample), sample
    assert not _notebook_words("seed 0x71756164, 10000000 flights, 2.215386439413696e-05 m^2, DOI 10.3390/drones7090557, "
                               "a 2-core x86-64 machine")


def test_the_design_notes_cite_no_ticket_brief_machine_commit_or_outside_path():
    found = [(p.relative_to(REPO).as_posix(), what, word) for p in _design_notes()
             for what, word in _notebook_words(p.read_text())]
    assert not found, found


def test_the_design_index_lists_its_pages_and_cites_the_paper_by_doi():
    index = (DOCS / "design.md").read_text()
    assert "10.3390/drones7090557" in index
    for page in ("status-against-the-paper", "mpc", "robust", "guard-and-faults", "real-time-factors"):
        assert f"(design/{page}.md)" in index, page
