"""The package as a user installs it: license, changelog, extras, a light front door."""
import subprocess
import sys
from pathlib import Path

import pytest

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import quadmpc

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
HEAVY = ("numpy", "numba", "scipy", "matplotlib", "dask", "distributed", "osqp", "daqp", "pandas")


def test_license_file_matches_pyproject():
    assert PYPROJECT["license"] == "MIT"
    assert PYPROJECT["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Permission is hereby granted, free of charge" in text and 'THE SOFTWARE IS PROVIDED "AS IS"' in text


def _changelog_sections():
    """{version: text} of CHANGELOG.md's ``## [VERSION]`` sections, in order."""
    import re
    text = (ROOT / "CHANGELOG.md").read_text()
    assert "Keep a Changelog" in text
    parts = re.split(r"^## \[([^\]]+)\].*$", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2]))


def test_changelog_has_unreleased_on_top_then_the_package_version():
    versions = list(_changelog_sections())
    assert versions[:2] == ["Unreleased", quadmpc.__version__], versions


def test_changelog_release_entry_lists_the_front_door_and_what_a_user_meets():
    release = _changelog_sections()[quadmpc.__version__]
    front = release[release.index("The front door"):]
    front = " ".join(front[:front.index("\n- ")].split())
    for name in quadmpc.__all__:
        assert f"`{name}`" in front, name
    for item in ("crazyflie", "path_reference", "as_rotorpy_trajectory", "--animate", "examples/",
                 "quadmpc[campaign]", "compiled loop", "robust", "export-c"):
        assert item in release, item
    for section in ("### Added",):
        assert section in release


def test_dask_is_the_campaign_extra_and_the_test_extra_installs_every_extra():
    core = " ".join(PYPROJECT["dependencies"])
    assert "dask" not in core
    extras = PYPROJECT["optional-dependencies"]
    assert any(r.startswith("dask[distributed]") for r in extras["campaign"])
    test = " ".join(extras["test"])
    installed = test[test.index("quadmpc[") + len("quadmpc["):test.index("]", test.index("quadmpc["))].split(",")
    assert set(installed) == set(extras) - {"test"}, installed   # the tests install every extra


def _imported_after(code):
    probe = (f"import sys\n{code}\n"
             f"print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return set(done.stdout.split())


def test_import_quadmpc_imports_nothing_heavy():
    assert _imported_after("import quadmpc") == set()


def test_front_door_names_resolve_on_first_use():
    assert "path_reference" in quadmpc.__all__ and "path_reference" in dir(quadmpc)
    for name in quadmpc.__all__:
        assert getattr(quadmpc, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        quadmpc.nope  # noqa: B018


def test_flying_a_closed_form_reference_needs_no_scipy_interpolate():
    got = _imported_after("import sys, quadmpc.sim, quadmpc.references\nquadmpc.references.AggressiveReference()\n"
                          "assert 'scipy.interpolate' not in sys.modules, 'scipy.interpolate imported'")
    assert "numba" in got  # the compiled loop


def test_campaign_package_imports_dask_only_to_fly():
    got = _imported_after("import quadmpc.campaign\nfrom quadmpc.campaign import campaign_config\n"
                          "campaign_config('aggressive')")
    assert not got & {"dask", "distributed"}


def test_the_readme_python_example_uses_only_the_front_door():
    import re
    from pathlib import Path

    import quadmpc
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text[text.index("## Use from Python"):]
    code = section[section.index("```python") + len("```python"):]
    code = code[:code.index("```")]
    assert "from quadmpc" not in code and "import quadmpc." not in code
    used = set(re.findall(r"quadmpc\.(\w+)", code))
    assert used and used <= set(quadmpc.__all__), used - set(quadmpc.__all__)
    for name in used:
        getattr(quadmpc, name)    # every name resolves
