"""Closed-loop runner: rates, held commands, measured state only, log, failure statuses."""
import numpy as np
import pytest

from quadmpc.plant import make_state
from quadmpc.references import AggressiveReference
from quadmpc.sensors import TABLE6
from quadmpc.sim import Command, Controller, LOG_COLUMNS, SimConfig, read_log_csv, simulate
from quadmpc.vehicle import PAPER

REQUIRED = ("t, x, y, z, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, x_ref, y_ref, z_ref, motor1_rpm, "
            "motor2_rpm, motor3_rpm, motor4_rpm, f_ext_x, f_ext_y, f_ext_z").split(", ")


class Recorder(Controller):
    """Hover command; records when and with what it was called."""
    name = "recorder"

    def __init__(self, rpm=None):
        self.rpm = rpm

    def reset(self):
        self.plans, self.updates, self.meas = [], [], []

    def plan(self, t, meas, reference):
        self.plans.append(t)

    def update(self, t, meas, reference):
        self.updates.append(t)
        self.meas.append(meas)
        rpm = np.full(4, PAPER.hover_rpm) if self.rpm is None else self.rpm
        return Command(rpm=rpm, thrust=0.0, torque_B=np.zeros(3), R_WB_des=np.eye(3),
                       w_B_des=np.zeros(3), dw_B_des=np.zeros(3))


def test_rates_and_log_shape():
    c = Recorder()
    r = simulate(PAPER, c, AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=1.0))
    assert r.status == "ok"
    np.testing.assert_allclose(np.diff(c.plans), 0.05)
    np.testing.assert_allclose(np.diff(c.updates), 0.005)
    assert len(r.log) == 201 and r.log.data.shape == (201, len(LOG_COLUMNS))
    assert set(REQUIRED) <= set(r.log.columns)
    np.testing.assert_allclose(r.log.position()[-1], 0.0, atol=1e-9)  # hover held


def test_controller_sees_measured_not_true_state():
    c = Recorder()
    r = simulate(PAPER, c, AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=0.2),
                 noise=TABLE6, seed=3)
    diffs = np.array([m.p_W for m in c.meas]) - r.log.position()
    assert np.all(np.abs(diffs) <= 0.05 + 1e-12) and np.max(np.abs(diffs)) > 0.01
    np.testing.assert_allclose(r.log[["x_meas", "y_meas", "z_meas"]], [m.p_W for m in c.meas])


def test_same_seed_same_log_bit_for_bit():
    args = (PAPER, Recorder(), AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=0.3))
    a = simulate(*args, noise=TABLE6, seed=11).log.data
    b = simulate(*args, noise=TABLE6, seed=11).log.data
    c = simulate(*args, noise=TABLE6, seed=12).log.data
    assert np.array_equal(a, b, equal_nan=True) and not np.array_equal(a, c, equal_nan=True)


def test_divergence_and_nan_stop_with_a_status():
    r = simulate(PAPER, Recorder(rpm=np.array([42000.0, 1200.0, 42000.0, 1200.0])), AggressiveReference(),
                 make_state(vehicle=PAPER), SimConfig(t_final=5.0, envelope=None))
    assert r.status.startswith("diverged at t=") and "rate" in r.status
    r = simulate(PAPER, Recorder(rpm=np.array([np.nan] * 4)), AggressiveReference(),
                 make_state(vehicle=PAPER), SimConfig(t_final=1.0))
    assert "non-finite motor command" in r.status and len(r.log) == 0


def test_log_csv_round_trip(tmp_path):
    r = simulate(PAPER, Recorder(), AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=0.2))
    f = tmp_path / "log.csv"
    r.log.to_csv(f)
    back = read_log_csv(f)
    assert back.columns == r.log.columns
    np.testing.assert_allclose(back.data, r.log.data, rtol=1e-8, atol=1e-12)
    assert f.read_text().splitlines()[0] == ",".join(LOG_COLUMNS)


def test_config_is_validated():
    with pytest.raises(ValueError, match="dt_attitude"):
        SimConfig(dt_attitude=0.0033)
    with pytest.raises(ValueError, match="t_final"):
        SimConfig(t_final=-1)


def test_a_nan_measurement_is_predicted_then_stops_the_flight_naming_the_fault():
    """Non-finite numbers never reach the motors: a position that turns NaN at 1 s (with valid
    True, as garbage arrives) is rejected and predicted for the guard's 2 s, then the flight
    stops with the named status; the motor commands stay finite throughout."""
    from quadmpc.control.registry import make_controller
    from quadmpc.interfaces import Measurement
    from quadmpc.sensors import Sensor

    class NaNAfterOneSecond(Sensor):
        def measure(self, t, x, a_true):
            m = super().measure(t, x, a_true)
            if t >= 1.0:
                return Measurement(m.t, m.p_W * np.nan, m.v_W, m.a_W, m.R_WB, m.w_B)
            return m

    ctrl = make_controller("proposed", PAPER)
    res = simulate(PAPER, ctrl, AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=4.0),
                   sensor=NaNAfterOneSecond())
    assert ctrl.guard.settings.max_predict[0] == 2.0
    assert res.status == "sensor fault: position garbage since 1.0 s", res.status
    assert np.all(np.isfinite(res.log["motor1_cmd_rpm"]))
    assert res.log.t[-1] == pytest.approx(3.0 - 5e-3)
    assert np.all(np.isnan(res.log["x_meas"][res.log.t >= 1.0]))


def test_log_columns_as_arrays_and_as_a_dataframe():
    pd = pytest.importorskip("pandas", reason="pandas is an extra: pip install 'quadmpc[pandas]'")
    r = simulate(PAPER, Recorder(), AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=0.1))
    x = r.log["x"]
    assert isinstance(x, np.ndarray) and x.shape == (21,)
    df = r.log.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == list(LOG_COLUMNS)
    np.testing.assert_array_equal(df["x"].to_numpy(), x)
    with pytest.raises(KeyError, match="no log column 'nope'"):
        r.log["nope"]
