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


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_each_worker_warms_every_kernel_starting_on_its_own_share(workers):
    """Every worker takes every warm-up flight once; the first len/workers flights of the workers
    are disjoint, so on a clean checkout they compile different kernels at once."""
    from conftest import worker_share
    jobs = list(range(11))
    orders = [worker_share(jobs, w, workers) for w in range(workers)]
    for order in orders:
        assert sorted(order) == jobs
    firsts = [set(order[:len(jobs) // workers]) for order in orders]
    assert sum(len(f) for f in firsts) == len(set().union(*firsts))


def test_the_warm_up_flies_every_compiled_controller_reproduce_flies():
    from conftest import warm_flights
    from quadmpc.control.registry import REGISTRY
    from quadmpc.report import report_controllers
    from quadmpc.scenarios import SCENARIOS
    jobs = warm_flights()
    flown = {c for sc in SCENARIOS.values() for c in report_controllers(sc, peers=True) if REGISTRY[c].compiled}
    assert {c for _, c, plan_only in jobs if not plan_only} == flown
    assert {sc for sc, _, _ in jobs} == set(SCENARIOS)
    assert any(plan_only for _, _, plan_only in jobs)


def test_long_tests_are_started_first_in_collection_order():
    class Item:
        def __init__(self, name, long):
            self.name, self.long = name, long

        def get_closest_marker(self, mark):
            return object() if mark == "long" and self.long else None

    from conftest import long_first
    items = [Item("a", False), Item("b", True), Item("c", False), Item("d", True)]
    assert [i.name for i in long_first(items)] == ["b", "d", "a", "c"]


@pytest.mark.long
def test_a_test_marked_long_runs_before_the_unmarked_tests_of_the_session(request):
    session_items = request.session.items
    first_unmarked = next(i for i, item in enumerate(session_items) if item.get_closest_marker("long") is None)
    assert session_items.index(request.node) < first_unmarked
