"""Figures: the library returns them and picks no matplotlib backend; the CLI saves them."""
import subprocess
import sys
from dataclasses import replace

import pytest

from quadmpc.plots import attitude_figure, trajectory_figure
from quadmpc.scenarios import get_scenario, run_scenario

T_SHORT = 1.0   # s, flight length of the figure tests


def _python(code):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()


def test_importing_the_library_leaves_the_backend_to_the_application():
    code = ("import matplotlib; matplotlib.use('svg')\n"
            "import quadmpc.plots, quadmpc.report, quadmpc.campaign.plots\n"
            "print(matplotlib.get_backend())")
    assert _python(code) == "svg"


def test_scenarios_and_campaigns_import_without_matplotlib():
    code = ("import sys\n"
            "import quadmpc.scenarios, quadmpc.campaign, quadmpc.control.controllers, quadmpc.cli\n"
            "print('matplotlib' in sys.modules)")
    assert _python(code) == "False"


@pytest.fixture(scope="module")
def flights():
    short = {name: replace(get_scenario(name), t_final=T_SHORT) for name in ("aggressive", "attitude")}
    return {name: (sc, run_scenario(sc, "proposed", windows=((0.0, T_SHORT),))) for name, sc in short.items()}


def test_figures_are_returned_not_saved(flights, tmp_path, monkeypatch):
    from matplotlib.figure import Figure
    import matplotlib.pyplot as plt
    monkeypatch.chdir(tmp_path)
    sc, r = flights["aggressive"]
    fig = trajectory_figure(sc, {"proposed": r})
    assert isinstance(fig, Figure) and len(fig.axes) == 6  # (a) path, (b)-(f)
    plt.close(fig)
    sc, r = flights["attitude"]
    fig = attitude_figure(sc, r)  # one result, not a dict
    assert isinstance(fig, Figure) and len(fig.axes) == 6  # attitude and body rate, 3 axes each
    plt.close(fig)
    assert list(tmp_path.iterdir()) == []  # nothing written: saving is the caller's
