"""How the suite spreads over the cores (pytest-xdist, ``-n auto --dist loadgroup`` in
pyproject.toml).

A test module that builds a set-up shared by several of its tests (a fixture of module, class
or package scope: a Dask cluster, a compiled C library, a flown campaign) keeps all its tests
on one worker, so the set-up is built once, as in a serial run; the tests of every other module
go to whichever worker is free. A module can name its own group with
``pytestmark = pytest.mark.xdist_group("name")``.

Numba's on-disk cache needs no coordination between workers: numba writes each cache file to a
unique temporary file and moves it into place, and treats a missing file or index entry as a
miss (numba's documentation, "Notes on Caching", cache sharing); two workers that compile one
function at once both compile it, and either file is a valid cache.
"""
from __future__ import annotations

import ast
from functools import lru_cache

import pytest

SHARED_SCOPES = ("module", "class", "package")
"""Fixture scopes whose set-up several tests of one module share."""


@lru_cache(maxsize=None)
def shares_a_setup(path):
    """Whether the test module at ``path`` defines a fixture of a :data:`SHARED_SCOPES` scope
    (read from its source: ``@pytest.fixture(scope="module")`` and the like)."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for dec in node.decorator_list:
                if isinstance(dec, ast.Call) and any(
                        k.arg == "scope" and isinstance(k.value, ast.Constant) and k.value.value in SHARED_SCOPES
                        for k in dec.keywords):
                    return True
    return False


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None and shares_a_setup(str(item.path)):
            item.add_marker(pytest.mark.xdist_group(item.path.name))
