"""Animations of a flight: timing (real time, at least 50 frames), the drawn vehicle, the file."""
import matplotlib

matplotlib.use("Agg")  # the test process draws off screen (the library chooses no backend)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import quadmpc  # noqa: E402
from quadmpc import animation  # noqa: E402
from quadmpc.animation import (MIN_FRAMES, animation_format, animation_timing, flight_animation,  # noqa: E402
                               flight_scene, save_animation)
from quadmpc.cli import main  # noqa: E402
from quadmpc.plant import make_state  # noqa: E402
from quadmpc.sim import SimConfig, simulate  # noqa: E402
from quadmpc.vehicle import CRAZYFLIE, PAPER  # noqa: E402


@pytest.fixture(scope="module")
def short_flight():
    """A 1.5 s flight of the Crazyflie along a short path (log every 5 ms)."""
    ref = quadmpc.path_reference([[0, 0, 1], [0.4, 0.2, 1.1], [0.6, 0.6, 1.0]], speed=0.6)
    res = simulate(CRAZYFLIE, quadmpc.make_controller("proposed", CRAZYFLIE), ref,
                   make_state(p=[0, 0, 1], vehicle=CRAZYFLIE), SimConfig(t_final=1.5))
    assert res.status == "ok"
    return res.log


@pytest.mark.parametrize("span", [1.0, 1.5, 3.0, 8.0, 12.0, 20.0, 60.0])
def test_timing_is_real_time_with_at_least_50_frames(span):
    tm = animation_timing(0.0, span)
    assert tm.n_frames >= MIN_FRAMES
    assert tm.slowdown == 1.0
    assert tm.interval_ms % 10 == 0 and 20 <= tm.interval_ms <= 100
    np.testing.assert_allclose(np.diff(tm.frame_times), tm.interval_ms / 1e3, rtol=1e-9)  # real time
    assert span - tm.interval_ms / 1e3 < tm.frame_times[-1] <= span + 1e-9                # the whole flight


def test_a_flight_too_short_for_50_real_time_frames_is_slowed_and_says_so():
    tm = animation_timing(0.0, 0.49)
    assert tm.n_frames == MIN_FRAMES and tm.interval_ms == 20
    assert tm.slowdown == pytest.approx(0.02 / (0.49 / 49), rel=1e-12)  # 2x
    assert tm.frame_times[-1] == pytest.approx(0.49)


@pytest.mark.parametrize("bad", [0, 15, 25, 2.0, True])
def test_bad_intervals_are_refused(bad):
    with pytest.raises(ValueError, match="interval"):
        animation_timing(0.0, 5.0, interval_ms=bad)
    with pytest.raises(ValueError, match="spans no time"):
        animation_timing(1.0, 1.0)


def test_frames_draw_the_vehicle_at_its_logged_pose(short_flight):
    log = short_flight
    anim = flight_scene(log, CRAZYFLIE)
    try:
        assert anim.timing.n_frames >= MIN_FRAMES and anim.vehicle_scale > 1.0   # a 4 cm arm, enlarged
        k = anim.timing.n_frames // 2
        artists = anim.draw(k)
        trail, stamp, arms, discs, axes = artists[0], artists[1], artists[2:6], artists[6:10], artists[10:13]
        i = int(np.searchsorted(log.t, anim.timing.frame_times[k] - 1e-9))
        p = log.position()[i]
        qw, qx, qy, qz = log[["qw", "qx", "qy", "qz"]][i]
        R = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()  # an independent quaternion convention
        r = anim.vehicle_scale * np.array(CRAZYFLIE.rotor_positions)
        for line, ri in zip(arms, r):
            xs, ys, zs = line.get_data_3d()
            np.testing.assert_allclose([xs[0], ys[0], zs[0]], p, atol=1e-12)
            np.testing.assert_allclose([xs[1], ys[1], zs[1]], p + R @ ri, atol=1e-12)
        for line, ri in zip(discs, r):   # each disc is centred on its rotor, in the rotor plane
            ring = np.array(line.get_data_3d()).T
            np.testing.assert_allclose(ring[:-1].mean(axis=0), p + R @ ri, atol=1e-9)
            np.testing.assert_allclose((ring - (p + R @ ri)) @ R[:, 2], 0.0, atol=1e-12)
        for line, e in zip(axes, R.T):   # body axes x, y, z: the columns of R_WB
            xs, ys, zs = line.get_data_3d()
            d = np.array([xs[1] - xs[0], ys[1] - ys[0], zs[1] - zs[0]])
            np.testing.assert_allclose(d / np.linalg.norm(d), e, atol=1e-12)
        xs, _, _ = trail.get_data_3d()
        assert len(xs) == i + 1
        assert stamp.get_text().strip() == f"t = {anim.timing.frame_times[k]:6.2f} s".strip()
    finally:
        matplotlib.pyplot.close(anim.fig)


def test_gif_has_the_frames_at_the_frame_interval(short_flight, tmp_path):
    anim = flight_animation(short_flight, CRAZYFLIE)
    path = save_animation(anim, tmp_path / "flight.gif", dpi=40)
    with Image.open(path) as im:
        assert im.n_frames == anim.timing.n_frames >= MIN_FRAMES
        assert im.info["duration"] == anim.timing.interval_ms
    with pytest.raises(ValueError, match=".gif or .mp4"):
        save_animation(anim, tmp_path / "flight.avi")


def test_mp4_when_ffmpeg_is_on_path(monkeypatch):
    monkeypatch.setattr(animation.shutil, "which", lambda name: "/usr/bin/ffmpeg" if name == "ffmpeg" else None)
    assert animation_format() == "mp4"
    monkeypatch.setattr(animation.shutil, "which", lambda name: None)
    assert animation_format() == "gif"
    with pytest.raises(ValueError, match="needs ffmpeg"):
        animation_format("mp4")


def test_cli_animate_writes_into_the_output_folder(tmp_path, capsys):
    path = tmp_path / "hop.csv"
    path.write_text("x,y,z\n0,0,1\n0.3,0,1.1\n")
    out = tmp_path / "out"
    code = main(["run", "--waypoints", str(path), "--speed", "0.3", "--vehicle", "hummingbird",
                 "--out", str(out), "--animate"])
    assert code == 0
    gif = out / "hop_proposed.gif"
    with Image.open(gif) as im:
        assert im.n_frames >= MIN_FRAMES
    assert "animation written to" in capsys.readouterr().err


@pytest.mark.parametrize("argv, word", [
    (["run", "aggressive", "--animate"], "--out"),
    (["run", "aggressive", "--animate", "--plan-only", "--out", "OUT"], "plan-only"),
])
def test_cli_animate_needs_a_flight_and_a_folder(argv, word, tmp_path, capsys):
    argv = [str(tmp_path / "o") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert word in err and err.count("\n") == 1 and "Traceback" not in err


def test_paper_vehicle_is_drawn_at_least_true_size(short_flight):
    anim = flight_scene(short_flight, PAPER)
    try:
        assert anim.vehicle_scale >= 1.0
    finally:
        matplotlib.pyplot.close(anim.fig)
