"""Sphinx configuration of quadmpc's documentation site (docs/design/documentation-site.md says why Sphinx).

Build (warnings are errors, internal links checked)::

    pip install -e '.[docs]'
    sphinx-build -W --keep-going -b html docs docs/_build/html

The examples gallery runs every example with ``--quick`` (short flights); set
``QUADMPC_DOCS_EXAMPLES=none`` to show the scripts without running them.
"""
import os
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
REPO = Path(os.environ.get("QUADMPC_DOCS_REPO", DOCS.parent)).resolve()
sys.path.insert(0, str(REPO / "src"))

import quadmpc  # noqa: E402

project = "quadmpc"
author = "quadmpc contributors"
copyright = "quadmpc contributors, MIT licence"
release = version = quadmpc.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "numpydoc",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_gallery_src", "**/README.md", "Thumbs.db", ".DS_Store"]
templates_path = []

# Links inside the site are checked: a Markdown link to a missing page or heading anchor is a
# warning (myst.xref_missing), and so is a reference role to a missing target (nitpicky).
nitpicky = True
# Type names in signatures and numpydoc's parameter lists come from numpy, numba and the standard
# library; no inventories are downloaded (the build needs no network), so those are not checked.
nitpick_ignore_regex = [(r"py:(class|obj|data|exc|func|meth|attr)", r"(?!quadmpc\.).*")]
# quadmpc's internal modules that docstrings name but the API reference does not document.
nitpick_ignore_regex += [(r"py:(mod|class|func|data|obj)", r"quadmpc\.(cli|sim\.compiled|control\.(mpc|estimation|controllers|names)"
                          r"|gym\.tasks)(\..*)?")]
nitpick_ignore = [("py:data", "quadmpc.control.registry.CONTROLLER_NAMES"), ("py:data", "quadmpc.scenarios.SCENARIOS"),
                  ("py:data", "quadmpc.references.DEFAULT_PATH_SPEED")]
myst_heading_anchors = 4
myst_enable_extensions = ["colon_fence"]
suppress_warnings = []

autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"
autodoc_mock_imports = []
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "furo"
html_title = f"quadmpc {release}"
html_static_path = []


# ---- the examples gallery (docs/_ext/quadmpc_gallery.py) ----
sys.path.insert(0, str(DOCS / "_ext"))
import quadmpc_gallery  # noqa: E402

RUN = os.environ.get("QUADMPC_DOCS_EXAMPLES", "quick")     # "quick": run each with --quick; "none": show only
os.environ.setdefault("QUADMPC_EXAMPLES_QUICK", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
sphinx_gallery_conf = {
    "examples_dirs": str(quadmpc_gallery.stage(REPO / "examples")),
    "gallery_dirs": "examples",
    "filename_pattern": r"." if RUN == "quick" else r"^$",
    "ignore_pattern": r"(__init__|_common)\.py$",
    "plot_gallery": "True" if RUN == "quick" else "False",
    "reset_argv": "quadmpc_gallery.reset_argv",
    "image_scrapers": ("matplotlib", "quadmpc_gallery.written_files"),
    "download_all_examples": False,
    "abort_on_example_error": True,
    "show_memory": False,
    "backreferences_dir": None,
    "within_subsection_order": "FileNameSortKey",
}


# ---- pages that other pages list: generated at build time, so new pages need no edit here ----
GUIDE_ORDER = ("index", "getting-started", "choosing-a-controller", "your-vehicle", "your-path",
               "comparing-controllers", "campaigns", "faults", "gymnasium", "rotorpy", "arena",
               "flight-controller")
"""The guide's reading order; a page not named here follows, alphabetically."""


def _title(path):
    for line in path.read_text().splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    return path.stem


def _guide_toctree():
    pages = sorted((DOCS / "guide").glob("*.md"), key=lambda p: (
        GUIDE_ORDER.index(p.stem) if p.stem in GUIDE_ORDER else len(GUIDE_ORDER), p.stem))
    if not pages:
        return "The guide's pages are not written yet.\n"
    return "```{toctree}\n:maxdepth: 1\n\n" + "".join(f"guide/{p.stem}\n" for p in pages) + "```\n"


def _unlisted_design_pages(text):
    listed = set(re.findall(r"\(design/([\w.-]+)\.md\)", text))
    return [p for p in sorted((DOCS / "design").glob("*.md")) if p.stem not in listed]


REPO_PAGES = {"readme": REPO / "README.md", "changelog": REPO / "CHANGELOG.md"}
"""Pages of the site that are files of the repository outside docs/ (docs/readme.md, docs/changelog.md)."""
_LINK = re.compile(r"(?<!!)(\[[^\]]*\]\()([^)\s]+)(\))")


def _site_links(text, source_dir, page_dir):
    """Markdown links of a page whose text lives in ``source_dir`` and whose site page lives in
    ``page_dir``: a link to README.md or CHANGELOG.md goes to their site pages; any other relative
    link is made relative to ``page_dir`` (a file that is not a page becomes a download)."""
    pages = {path.resolve(): DOCS / f"{name}.md" for name, path in REPO_PAGES.items()}

    def fix(m):
        target = m.group(2)
        if re.match(r"[a-z][a-z0-9+.-]*:|#", target):
            return m.group(0)
        file, hash_, anchor = target.partition("#")
        dest = (source_dir / file).resolve()
        if dest.is_relative_to(DOCS.parent) and not dest.is_relative_to(DOCS):
            dest = REPO / dest.relative_to(DOCS.parent)     # docs/ copied elsewhere (tests): the repository's file
        elif dest.is_relative_to(REPO / "docs"):
            dest = DOCS / dest.relative_to(REPO / "docs")   # the README's links into docs/, wherever docs/ is
        dest = pages.get(dest, dest)
        return m.group(1) + os.path.relpath(dest, page_dir).replace(os.sep, "/") + hash_ + anchor + m.group(3)
    return _LINK.sub(fix, text)


def _generated_lists(app, docname, source):
    """The repository's README and CHANGELOG as pages; links to them from any page; the guide's
    toctree; the design pages that docs/design.md does not list yet (added to its list and, in place
    of its toctree's last line ``design/*``, to its toctree)."""
    page = Path(app.env.doc2path(docname))
    if docname in REPO_PAGES:
        source[0] = _site_links(REPO_PAGES[docname].read_text(), REPO, DOCS)
        return
    if page.suffix == ".md":
        source[0] = _site_links(source[0], page.parent, page.parent)
    if docname == "guide":
        source[0] = source[0].replace("<!-- guide-pages", _guide_toctree() + "\n<!-- guide-pages", 1)
    elif docname == "design":
        extra = _unlisted_design_pages(source[0])
        items = "".join(f"- [{_title(p)}](design/{p.stem}.md)\n" for p in extra)
        source[0] = source[0].replace("<!-- design-pages", items + "\n<!-- design-pages", 1)
        source[0] = source[0].replace("\ndesign/*\n", "\n" + "".join(f"design/{p.stem}\n" for p in extra), 1)


def setup(app):
    from pygments.lexers.special import TextLexer
    app.add_lexer("csv", TextLexer)         # waypoint files in the guide: shown as text
    app.connect("source-read", _generated_lists)
