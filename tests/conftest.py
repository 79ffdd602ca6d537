"""How the suite spreads over the cores (pytest-xdist, ``-n auto --dist loadgroup`` in
pyproject.toml).

The tests that use a set-up their module shares (a fixture of module, class or package scope
defined in the module: a Dask cluster, a compiled C library, a flown campaign) stay together on
one worker, so the set-up is built once, as in a serial run; every other test goes to whichever
worker is free. A module can name its own group with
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
def shared_setups(path):
    """The names of the fixtures of a :data:`SHARED_SCOPES` scope the test module at ``path``
    defines (read from its source: ``@pytest.fixture(scope="module")`` and the like, under the
    function's name or the decorator's ``name=``)."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for dec in node.decorator_list:
                if not isinstance(dec, ast.Call):
                    continue
                kw = {k.arg: k.value.value for k in dec.keywords if isinstance(k.value, ast.Constant)}
                if kw.get("scope") in SHARED_SCOPES:
                    names.add(kw.get("name", node.name))
    return frozenset(names)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None and shared_setups(str(item.path)) & set(item.fixturenames):
            item.add_marker(pytest.mark.xdist_group(item.path.name))
