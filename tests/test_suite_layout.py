"""How the suite spreads over the cores (tests/conftest.py): a module with a fixture of module,
class or package scope keeps its tests on one worker; a module with function-scoped fixtures
only does not."""
import textwrap
from pathlib import Path

import pytest
from conftest import SHARED_SCOPES, shares_a_setup


@pytest.mark.parametrize("scope", SHARED_SCOPES)
def test_a_module_scoped_setup_keeps_its_module_together(tmp_path, scope):
    f = tmp_path / f"test_{scope}.py"
    f.write_text(textwrap.dedent(f"""
        import pytest

        @pytest.fixture(scope="{scope}")
        def shared():
            return 1
        """))
    assert shares_a_setup(str(f))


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
    assert not shares_a_setup(str(f))


def test_the_suites_module_scoped_setups_are_found():
    here = Path(__file__).parent
    assert shares_a_setup(str(here / "test_campaign.py"))       # its Dask cluster, built once
    assert not shares_a_setup(str(here / "test_check.py"))
