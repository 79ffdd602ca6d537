"""The examples gallery's staging, arguments and image scraper (named by string in conf.py, so that
Sphinx can cache its configuration)."""
import ast
import os
import re
import shutil
from pathlib import Path

STAGE = Path(__file__).resolve().parent.parent / "_gallery_src"
"""Where the examples are staged and run (docs/_gallery_src, not under version control)."""

HEADER = """Examples
========

Each script runs from a clone as ``python examples/NAME.py [--quick] [--out DIR]``: ``--quick``
(or ``QUADMPC_EXAMPLES_QUICK=1``) flies short flights, ``--out`` is the folder it writes to. Each
page shows the script with what it printed and the figures it wrote when this site was built,
with ``--quick``.
"""


_ORIGINALS = {}
"""The examples' own sources, by file name."""
_SOURCES = {}
"""The examples' own paths, by file name."""


def stage(examples):
    """Copy ``examples/*.py`` into :data:`STAGE`, each example's first docstring line made its title."""
    if STAGE.exists():
        shutil.rmtree(STAGE)
    STAGE.mkdir()
    (STAGE / "GALLERY_HEADER.rst").write_text(HEADER)
    for f in sorted(Path(examples).glob("*.py")):
        _SOURCES[f.name] = f.resolve()
        text = _ORIGINALS[f.name] = f.read_text()
        if not f.name.startswith("_"):
            m = re.match(r'((?:#[^\n]*\n|\s)*)("""|\'\'\')([^\n]*)\n', text)
            if m:
                title = m.group(3).strip().rstrip(".")
                text = text[:m.end(2)] + title + "\n" + "=" * len(title) + "\n\n" + text[m.end():]
        (STAGE / f.name).write_text(text)
    return STAGE


def _out(src_file):
    return STAGE / "out" / Path(src_file).stem


def reset_argv(gallery_conf, script_vars):
    """An example's command line under the gallery: ``--quick`` and its own ``--out`` folder, for the
    scripts that take them (``examples/_common.example_args``)."""
    src = Path(script_vars["src_file"])
    text = src.read_text()
    # sphinx-gallery runs a script with ``__doc__ = ""`` (it shows the docstring as the page's text);
    # the examples read their docstring (argparse's description), so they get the original one.
    # It also runs them without ``__file__``; the examples find their data files beside themselves.
    original = _ORIGINALS.get(src.name)
    if original is not None:
        script_vars["example_globals"]["__doc__"] = ast.get_docstring(ast.parse(original), clean=False)
        script_vars["example_globals"]["__file__"] = os.fspath(_SOURCES[src.name])
    argv = []
    if "example_args" in text:
        out = _out(src)
        out.mkdir(parents=True, exist_ok=True)
        argv = ["--quick", "--out", os.path.relpath(out, src.parent)]   # it runs in its folder: printed paths stay short
    elif "--quick" in text:
        argv = ["--quick"]
    return argv


_SEEN = set()


def written_files(block, block_vars, gallery_conf):
    """Image scraper: the PNG and GIF files an example wrote into its ``--out`` folder."""
    from sphinx_gallery.scrapers import figure_rst
    out = _out(block_vars["src_file"])
    paths = []
    for f in sorted(out.rglob("*")) if out.exists() else []:
        if f.suffix.lower() in (".png", ".gif") and f not in _SEEN:
            _SEEN.add(f)
            target = Path(next(block_vars["image_path_iterator"])).with_suffix(f.suffix.lower())
            shutil.copyfile(f, target)
            paths.append(os.fspath(target))
    return figure_rst(paths, gallery_conf["src_dir"])
