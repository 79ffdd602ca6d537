"""How the suite spreads over the cores (tests/conftest.py): the tests that use a fixture of
module, class or package scope of their module stay on one worker; fixtures of function scope
leave tests free."""
import textwrap
from pathlib import Path

import pytest
from conftest import SHARED_SCOPES, shared_setups


@pytest.mark.parametrize("scope", SHARED_SCOPES)
def test_a_module_scoped_setup_keeps_its_module_together(tmp_path, scope):
    f = tmp_path / f"test_{scope}.py"
    f.write_text(textwrap.dedent(f"""
        import pytest

        @pytest.fixture(scope="{scope}")
        def shared():
            return 1

        @pytest.fixture(scope="{scope}", name="renamed")
        def _built_once():
            return 2

        @pytest.fixture
        def plain():
            return 3
        """))
    assert shared_setups(str(f)) == {"shared", "renamed"}


def test_function_scoped_fixtures_leave_the_tests_free(tmp_path):
    f = tmp_path / "test_free.py"
    f.write_text(textwrap.dedent("""
        import pytest

        @pytest.fixture
        def plain():
            return 1

        @pytest.fixture(scope="function", autouse=True)
        def explicit():
            return 2

        SCOPE = "module"     # a string elsewhere is not a fixture's scope
        """))
    assert shared_setups(str(f)) == frozenset()


def test_the_suites_module_scoped_setups_are_found():
    here = Path(__file__).parent
    assert "cluster" in shared_setups(str(here / "test_campaign.py"))    # its Dask cluster, built once
    assert shared_setups(str(here / "test_check.py")) == frozenset()


@pytest.fixture(scope="module")
def built_once():
    return object()


def test_a_test_using_its_modules_shared_setup_is_grouped_with_the_module(request, built_once):
    mark = request.node.get_closest_marker("xdist_group")
    assert mark is not None and mark.args == ("test_suite_layout.py",)


def test_a_test_using_no_shared_setup_is_free(request):
    assert request.node.get_closest_marker("xdist_group") is None
