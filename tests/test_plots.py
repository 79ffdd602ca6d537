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


def _visible_texts(artist):
    from matplotlib.text import Text
    return [t for t in artist.findobj(Text) if t.get_visible() and t.get_text().strip()]


def test_the_actual_lines_label_of_each_panel_is_not_covered(flights):
    """Panels (b)-(f) name the controller of their "actual" lines; the name lies outside every
    panel's data area (where lines and legends are drawn) and overlaps no legend and no other
    text of the figure, at the resolution the CLI saves."""
    import matplotlib.pyplot as plt
    from quadmpc.plots import FIGURE_DPI
    sc, r = flights["aggressive"]
    fig = trajectory_figure(sc, {"proposed": r})
    fig.set_dpi(FIGURE_DPI)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    legend_texts = {id(t) for leg in legends for t in _visible_texts(leg)}
    texts = [t for t in _visible_texts(fig) if id(t) not in legend_texts]
    for ax in fig.axes[1:]:
        labels = [t for t in _visible_texts(ax) if "actual: proposed" in t.get_text() and id(t) not in legend_texts]
        assert len(labels) == 1, [t.get_text() for t in _visible_texts(ax)]
        box = labels[0].get_window_extent(renderer)
        assert fig.bbox.contains(box.x0, box.y0) and fig.bbox.contains(box.x1, box.y1)
        for other in fig.axes:
            assert not box.overlaps(other.get_window_extent(renderer)), (labels[0].get_text(), other.get_title())
        for leg in legends:
            assert not box.overlaps(leg.get_window_extent(renderer)), labels[0].get_text()
        for t in texts:
            if t is not labels[0]:
                assert not box.overlaps(t.get_window_extent(renderer)), (labels[0].get_text(), t.get_text())
    plt.close(fig)
