"""Every script in examples/ runs, in its short form (``QUADMPC_EXAMPLES_QUICK=1``).

The runner picks up every ``examples/*.py`` (``_*.py`` are helpers). An example that imports
an optional dependency (RotorPy, Dask, gymnasium) is skipped only when that dependency is not
installed; the import is read from the script's source.
"""
import ast
import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCRIPTS = sorted(p for p in EXAMPLES.glob("*.py") if not p.name.startswith("_"))
OPTIONAL = {"rotorpy": "rotorpy", "quadmpc.campaign": "distributed", "gymnasium": "gymnasium"}
"""An import in an example (module or its prefix) -> the distribution it needs."""
EXAMPLE_TIMEOUT = 300  # s: a hung example fails instead of stalling CI


def _needs(script):
    needs = set()
    for node in ast.walk(ast.parse(script.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
        for name in names:
            for prefix, dist in OPTIONAL.items():
                if name == prefix or name.startswith(prefix + "."):
                    needs.add(dist)
    return needs


def test_the_examples_the_package_promises_are_there():
    names = {p.stem for p in SCRIPTS}
    assert {"own_vehicle", "own_path", "quadmpc_in_rotorpy", "rotorpy_controller_on_paper_references",
            "campaign", "animation", "compare_controllers", "gym_expert_dataset"} <= names


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_example_runs(script, tmp_path):
    missing = [d for d in sorted(_needs(script)) if importlib.util.find_spec(d) is None]
    if missing:
        pytest.skip(f"{script.name} needs {', '.join(missing)} (an extra of quadmpc)")
    env = dict(os.environ, QUADMPC_EXAMPLES_QUICK="1", MPLBACKEND="Agg")
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, str(script), "--out", str(tmp_path / "out")], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=EXAMPLE_TIMEOUT)
    print(f"{script.name}: {time.perf_counter() - t0:.1f} s\n{done.stdout}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip(), "an example says what it did"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_every_example_takes_quick_and_out_from_the_shared_parser(script):
    """One --quick flag and one environment variable for all: each example parses its options
    through examples/_common.py's example_args and reads no environment of its own."""
    source = script.read_text()
    calls = [n for n in ast.walk(ast.parse(source)) if isinstance(n, ast.Call)
             and getattr(n.func, "id", getattr(n.func, "attr", None)) == "example_args"]
    assert calls, f"{script.name} does not parse its options with example_args"
    assert "os.environ" not in source and "argparse" not in source, script.name
    assert "--quick" in ast.get_docstring(ast.parse(source)), f"{script.name}'s usage line names --quick"
