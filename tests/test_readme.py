"""The README's commands and its Python snippet run as written.

The shell commands of every ```bash block are run from a scratch folder that holds the
repository's ``examples/`` (so the README's relative paths resolve, and what they write lands
outside the repository), with ``quadmpc`` (or ``.venv/bin/quadmpc``) run as this
interpreter's ``python -m quadmpc.cli``. Steps that set up an environment are not run: creating
the venv, ``pip install`` (it needs the network and would change the environment under test)
and activating the venv (this interpreter already has quadmpc installed), and the test command
``python -m pytest`` (it is the suite this test belongs to). ``quadmpc reproduce`` runs with
``--quick``, its documented short form.
"""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
CLI = [sys.executable, "-m", "quadmpc.cli"]
TIMEOUT = 600  # s: the commands are short flights; a hang fails instead of stalling CI
README_LINES = 150


def _blocks(lang):
    return re.findall(rf"^```{lang}\n(.*?)^```", README, flags=re.M | re.S)


def shell_steps():
    """(command, argv or None, why not run) for each step of each README shell command; the
    steps of ``a && b`` are listed one by one."""
    steps = []
    for block in _blocks("bash"):
        for line in block.splitlines():
            words = shlex.split(line, comments=True)
            if not words:
                continue
            part = []
            for word in words + ["&&"]:
                if word != "&&":
                    part.append(word)
                    continue
                steps.append((" ".join(part), *_argv(part)))
                part = []
    return steps


def _argv(words):
    """(argv to run, None) or (None, the reason it is not run)."""
    head = words[0]
    if head in (".", "source"):
        return None, "activates the venv; this interpreter has quadmpc installed"
    if head == "python3" and words[1:3] == ["-m", "venv"]:
        return None, "creates a venv; the test runs in the one it has"
    if head.endswith("pip") or "pip" in words[:3]:
        return None, "pip install needs the network and would change the environment under test"
    if "pytest" in words:
        return None, "the test command runs the suite this test belongs to"
    if head in ("quadmpc", ".venv/bin/quadmpc"):
        argv = CLI + words[1:]
        if words[1] == "reproduce":
            argv.append("--quick")
        return argv, None
    raise AssertionError(f"README command {' '.join(words)!r}: the test does not know how to run it")


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    (folder / "examples").symlink_to(ROOT / "examples")
    return folder


_RUNS = {}


def _run(argv, cwd):
    """``argv`` run once per session from ``cwd`` (the table test reads the first flight's run)."""
    key = tuple(argv)
    if key not in _RUNS:
        _RUNS[key] = subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT)
    return _RUNS[key]


def _env():
    return dict(os.environ, MPLBACKEND="Agg",
                PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")])))


def test_the_readme_is_short():
    assert len(README.splitlines()) <= README_LINES


def test_the_quick_start_is_two_commands_and_the_first_flight_three():
    quick = README[README.index("## Quick start"):README.index("\n## ", README.index("## Quick start") + 1)]
    assert len(re.findall(r"^```bash\n(.+)\n```", quick, flags=re.M)) == 2
    first = README[README.index("## A first flight"):]
    first = _blocks_in(first[:first.index("\n## ", 1)])
    assert len(first) == 3 and all(c.startswith("quadmpc run") for c in first)
    assert any("--controller all" in c for c in first) and any("--waypoints" in c for c in first)


def _blocks_in(text):
    return [line for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.M | re.S)
            for line in block.splitlines() if line.strip()]


def test_every_readme_command_is_run_or_skipped_for_a_stated_reason():
    steps = shell_steps()
    run = [s for s in steps if s[1] is not None]
    assert len(run) >= 4, steps             # reproduce and the three first flights at least
    assert all(why for _, argv, why in steps if argv is None)


@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
@pytest.mark.parametrize("command, argv, why", [pytest.param(*s, id=s[0]) for s in shell_steps()])
def test_readme_command_runs(command, argv, why, scratch):
    if argv is None:
        pytest.skip(f"{command}: {why}")
    done = _run(argv, scratch)
    assert done.returncode == 0, f"{command}\n{done.stderr[-3000:]}"
    if argv[len(CLI)] == "run":
        table = done.stdout.splitlines()
        assert "lower is better" in table[0] and table[1].startswith("controller") and len(table) > 2, done.stdout
    else:
        assert done.stdout.strip(), f"{command} says what it did"
    if argv[len(CLI)] == "reproduce":
        out = Path(argv[argv.index("--out") + 1])
        report = (scratch / out / "report.md").read_text()
        assert "Quick run" in report and "## Table 3" in report and "## Table 7" in report


def test_readme_python_snippet_runs_as_pasted(scratch):
    (snippet,) = _blocks("python")
    done = subprocess.run([sys.executable, "-c", snippet], cwd=scratch, env=_env(), capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert lines[0].startswith("ok ") and lines[1].startswith("ok "), done.stdout   # both flights flown
    assert (scratch / "path_robust.csv").exists()


def test_the_first_flights_printed_table_is_what_the_cli_prints(scratch):
    """The table shown in the README is the CLI's output of its first flight, line for line."""
    shown = README[README.index("## A first flight"):]
    shown = re.search(r"```text\n(.*?)\n```", shown, flags=re.S).group(1).splitlines()
    done = _run(CLI + ["run", "aggressive"], scratch)
    assert done.returncode == 0, done.stderr
    printed = done.stdout.splitlines()
    number = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]\d+)?")
    assert [number.sub("#", line) for line in printed] == [number.sub("#", line) for line in shown]
    # printed to 3 significant digits, so within 0.5 % of each other after rounding; the loop
    # itself repeats far closer than that on any CPU (tests/test_loop.py's bounds)
    for got, want in zip(printed[2:], shown[2:]):
        for g, w in zip(number.findall(got), number.findall(want)):
            assert float(g) == pytest.approx(float(w), rel=1e-2), (got, want)
