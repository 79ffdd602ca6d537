"""The offboard setpoint stream (quadmpc.integrations.crazyflie) through cflib's own encoder.

Packets are captured at cflib's link layer (a CRTP driver that records what
``Crazyflie.send_packet`` hands it) and decoded here independently, from the firmware's
``struct fullStatePacket_s`` and ``quatdecompress`` (crazyflie-firmware 2026.08,
src/modules/src/crtp_commander_generic.c, src/modules/interface/quatcompress.h).

Tolerances, from the packet's quantisation: cflib sends ``int(1000 * v)`` (truncation), so a
position, velocity, acceleration or rate comes back within 1e-3 of its unit. The quaternion
sends its three smallest components with 9 bits over [0, 1/sqrt(2)], rounded: each within
QUAT_STEP/2 = (1/sqrt(2))/511/2 = 6.92e-4; the largest is rebuilt as sqrt(1 - sum), within
3 QUAT_STEP/2 to first order (it is >= 1/2 and the others' norm is <= sqrt(3)/2); the rotation
it encodes is then within 2 |dq| <= 2 * sqrt(3 + 9) QUAT_STEP/2 = 4.8e-3 rad of the sent one.
"""
import math
import struct

import numpy as np
import pytest

cflib = pytest.importorskip("cflib", reason="cflib is the 'crazyflie' extra (pip install 'quadmpc[crazyflie]')")
from cflib.crazyflie import Crazyflie  # noqa: E402
from cflib.crtp.crtpdriver import CRTPDriver  # noqa: E402

from quadmpc.integrations import crazyflie as cfi  # noqa: E402
from quadmpc.scenarios import get_scenario  # noqa: E402

G = 9.81                      # quadmpc.vehicle.G, the flatness's gravity
WIRE = 1e-3                   # one unit of an int16 field (mm, mm/s, mm/s^2, mrad/s)
QUAT_STEP = (1.0 / math.sqrt(2.0)) / 511.0
ROT_TOL = 2.0 * math.sqrt(12.0) * QUAT_STEP / 2.0 * 1.01   # rotation angle bound, rad (+1 %)

PORT_GENERIC = 0x07           # CRTP_PORT_SETPOINT_GENERIC
TYPE_STOP, TYPE_FULL_STATE, META_NOTIFY_STOP = 0, 6, 0


class CaptureDriver(CRTPDriver):
    """A CRTP link that records every packet cflib sends (and never receives)."""

    def __init__(self, clock=None):
        super().__init__()
        self.clock = clock
        self.packets = []          # (time, port, channel, bytes)
        self.needs_resending = False

    def connect(self, uri, radio_link_statistics_callback, link_error_callback):
        pass

    def send_packet(self, pk):
        self.packets.append((self.clock() if self.clock else None, pk.port, pk.channel, bytes(pk.data)))

    def receive_packet(self, wait=0):
        return None

    def get_status(self):
        return "capture"

    def get_name(self):
        return "capture"

    def close(self):
        pass


def captured_commander(clock=None):
    cf = Crazyflie()
    cf.link = CaptureDriver(clock)     # set after construction: no receive thread is started
    return cf.commander, cf.link


def quat_decompress(comp):
    """The firmware's quatdecompress, written from quatcompress.h: [x, y, z, w]."""
    mask = (1 << 9) - 1
    i_largest = comp >> 30
    q = [0.0] * 4
    sum_sq = 0.0
    for i in (3, 2, 1, 0):
        if i != i_largest:
            mag, negbit = comp & mask, (comp >> 9) & 1
            comp >>= 10
            q[i] = (-1.0 if negbit else 1.0) * (1.0 / math.sqrt(2.0)) * mag / mask
            sum_sq += q[i] * q[i]
    q[i_largest] = math.sqrt(1.0 - sum_sq)
    return np.array(q), i_largest


def decode_full_state(data):
    """struct fullStatePacket_s after the type byte: 9 int16, int32 quat, 3 int16 (packed, LE)."""
    assert data[0] == TYPE_FULL_STATE and len(data) == 1 + 9 * 2 + 4 + 3 * 2
    vals = struct.unpack("<9hI3h", data[1:])
    mm = np.array(vals[:9], float) / 1000.0
    q, i_largest = quat_decompress(vals[9])
    return {"p": mm[0:3], "v": mm[3:6], "a": mm[6:9], "q": q, "i_largest": i_largest,
            "w_mrad": np.array(vals[10:13], float)}


def rot_xyzw(q):
    """Rotation body -> world of the unit quaternion [x, y, z, w]."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotation_angle(Ra, Rb):
    return math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1.0) / 2.0)))


class SimClock:
    """A monotonic clock advanced only by sleep (plus an optional oversleep schedule)."""

    def __init__(self, oversleep=None):
        self.t, self.calls, self.oversleep = 1000.0, 0, oversleep or {}

    def clock(self):
        return self.t

    def sleep(self, dt):
        assert dt > 0.0
        self.t += dt + self.oversleep.pop(self.calls, 0.0)
        self.calls += 1


@pytest.fixture(scope="module")
def lemniscate():
    return get_scenario("lemniscate").make_reference()


def test_packets_carry_the_references_position_velocity_acceleration_within_one_wire_unit(lemniscate):
    commander, link = captured_commander()
    ts = np.linspace(0.0, 12.0, 61)
    y_prev = None
    for t in ts:
        sp, y_prev = cfi.full_state_setpoint(lemniscate, t, y_prev)
        cfi.send_full_state(commander, sp)
    assert len(link.packets) == len(ts)
    for (_, port, channel, data), t in zip(link.packets, ts):
        assert (port, channel) == (PORT_GENERIC, 0)
        d = decode_full_state(data)
        s = lemniscate.sample(t)
        for key, want in (("p", s.p), ("v", s.v), ("a", s.a)):
            assert np.max(np.abs(d[key] - want)) < WIRE + 1e-9, (key, t)


def test_quaternion_is_body_to_world_with_thrust_axis_and_heading_of_the_reference(lemniscate):
    commander, link = captured_commander()
    y_prev = None
    ts = np.linspace(0.0, 12.0, 49)
    for t in ts:
        sp, y_prev = cfi.full_state_setpoint(lemniscate, t, y_prev)
        cfi.send_full_state(commander, sp)
    for (_, _, _, data), t in zip(link.packets, ts):
        d = decode_full_state(data)
        s = lemniscate.sample(t)
        R = rot_xyzw(d["q"])
        z_want = (s.a + np.array([0.0, 0.0, G])) / np.linalg.norm(s.a + np.array([0.0, 0.0, G]))
        # Eq. (35): z_b along a + g e3; x_b in the plane of z_b and x_c = [cos yaw, sin yaw, 0]
        assert math.acos(min(1.0, R[:, 2] @ z_want)) < ROT_TOL, t
        x_c = np.array([math.cos(s.yaw), math.sin(s.yaw), 0.0])
        assert abs(R[:, 1] @ x_c) < ROT_TOL, t
        assert R[:, 0] @ x_c > 0.0, t


def test_rates_arrive_as_milliradians_per_second_of_the_body_rates(lemniscate):
    """The firmware reads the rate fields as mrad/s; cflib's docstring says deg/s."""
    commander, link = captured_commander()
    h = 1e-4
    ts = np.linspace(0.5, 11.5, 23)
    largest = 0.0
    for t in ts:
        sp, _ = cfi.full_state_setpoint(lemniscate, t)
        cfi.send_full_state(commander, sp)
        # independent: w_B from the attitude's time derivative, [w]x = R^T dR/dt (central
        # difference, error O(h^2 |d^3R/dt^3|) ~ 1e-7 rad/s here)
        Rm = rot_xyzw(cfi.full_state_setpoint(lemniscate, t - h)[0].q_WB_xyzw)
        Rp = rot_xyzw(cfi.full_state_setpoint(lemniscate, t + h)[0].q_WB_xyzw)
        R = rot_xyzw(sp.q_WB_xyzw)
        W = R.T @ (Rp - Rm) / (2.0 * h)
        w_fd = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2.0
        d = decode_full_state(link.packets[-1][3])
        assert np.max(np.abs(d["w_mrad"] / 1000.0 - w_fd)) < WIRE + 1e-5, t
        largest = max(largest, float(np.max(np.abs(w_fd))))
    assert largest > 1.0   # rates large enough that deg/s (x57) or rad/s unscaled would fail


def test_quaternion_survives_compression_within_its_bound(lemniscate):
    commander, link = captured_commander()
    for t in np.linspace(0.0, 12.0, 97):
        sp, _ = cfi.full_state_setpoint(lemniscate, t)
        cfi.send_full_state(commander, sp)
        d = decode_full_state(link.packets[-1][3])
        q = sp.q_WB_xyzw if sp.q_WB_xyzw[d["i_largest"]] >= 0 else -sp.q_WB_xyzw
        small = [i for i in range(4) if i != d["i_largest"]]
        assert np.max(np.abs(d["q"][small] - q[small])) <= QUAT_STEP / 2 * 1.01
        assert abs(d["q"][d["i_largest"]] - q[d["i_largest"]]) <= 3 * QUAT_STEP / 2 * 1.01
        assert rotation_angle(rot_xyzw(d["q"]), rot_xyzw(sp.q_WB_xyzw)) < ROT_TOL


def test_stream_sends_at_100_hz_on_the_clock_and_notifies_stop_at_the_end(lemniscate):
    clk = SimClock()
    commander, link = captured_commander(clk.clock)
    res = cfi.FullStateStreamer(commander, lemniscate, t_final=1.0, clock=clk.clock, sleep=clk.sleep).run()
    assert (res.sent, res.skipped, res.reason) == (101, 0, "end")
    assert res.t_last == pytest.approx(1.0, abs=1e-12)
    full = [p for p in link.packets if p[2] == 0 and p[3][0] == TYPE_FULL_STATE]
    times = np.array([p[0] for p in full]) - 1000.0
    np.testing.assert_allclose(times, np.arange(101) * 0.01, atol=1e-9)
    for (t_send, _, _, data), k in zip(full, range(101)):
        assert np.max(np.abs(decode_full_state(data)["p"] - lemniscate.sample(k * 0.01).p)) < WIRE + 1e-9
    _, port, channel, data = link.packets[-1]
    assert (port, channel, data[0]) == (PORT_GENERIC, 1, META_NOTIFY_STOP) and len(link.packets) == 102


def test_a_late_wakeup_skips_to_the_present_instead_of_bursting(lemniscate):
    clk = SimClock(oversleep={10: 0.035})      # the 11th sleep ends 3.5 periods late
    commander, link = captured_commander(clk.clock)
    res = cfi.FullStateStreamer(commander, lemniscate, t_final=0.5, clock=clk.clock, sleep=clk.sleep).run()
    assert res.skipped == 3 and res.sent == 51 - 3
    full = [p for p in link.packets if p[2] == 0 and p[3][0] == TYPE_FULL_STATE]
    periods = [int(math.floor((p[0] - 1000.0) / 0.01 + 1e-6)) for p in full]   # the period the clock is in
    assert np.all(np.diff(periods) >= 1)           # never two setpoints in one period
    assert periods[11] == 14                       # resumed in the present period
    for (_, _, _, data), k in zip(full, periods):   # each carries the reference of its period
        assert np.max(np.abs(decode_full_state(data)["p"] - lemniscate.sample(k * 0.01).p)) < WIRE + 1e-9


def test_stop_ends_the_stream_with_a_notify_and_on_end_stop_cuts_the_motors_first(lemniscate):
    for on_end, tail in (("notify", [(1, META_NOTIFY_STOP)]), ("stop", [(0, TYPE_STOP), (1, META_NOTIFY_STOP)])):
        clk = SimClock()
        commander, link = captured_commander(clk.clock)
        streamer = cfi.FullStateStreamer(commander, lemniscate, t_final=1.0, on_end=on_end, clock=clk.clock,
                                         sleep=lambda dt: (clk.sleep(dt), streamer.stop() if clk.calls == 20 else None))
        res = streamer.run()
        assert res.reason == "stopped" and res.sent == 21   # the 21st was due before the stop was seen
        assert [(p[2], p[3][0]) for p in link.packets[-len(tail):]] == tail
        assert all(p[3][0] == TYPE_FULL_STATE for p in link.packets[:-len(tail)])


def test_an_exception_mid_stream_sends_stop_then_notify_and_is_raised(lemniscate):
    """Ctrl-C during the 31st wait: the motors are stopped and the priority released."""
    clk = SimClock()

    def sleep(dt):
        clk.sleep(dt)
        if clk.calls == 30:
            raise KeyboardInterrupt

    commander, link = captured_commander(clk.clock)
    with pytest.raises(KeyboardInterrupt):
        cfi.FullStateStreamer(commander, lemniscate, t_final=1.0, clock=clk.clock, sleep=sleep).run()
    assert [(p[2], p[3][0]) for p in link.packets[-2:]] == [(0, TYPE_STOP), (1, META_NOTIFY_STOP)]
    assert len(link.packets) == 30 + 2 and all(p[3][0] == TYPE_FULL_STATE for p in link.packets[:-2])


class FailingReference:
    """The lemniscate until ``t_fail``, then an error (a reference that breaks mid-flight)."""

    def __init__(self, reference, t_fail):
        self.reference, self.t_fail, self.duration = reference, t_fail, reference.duration

    def sample(self, t):
        if t >= self.t_fail:
            raise RuntimeError("reference failed")
        return self.reference.sample(t)


def test_a_reference_that_fails_or_leaves_the_packets_range_sends_nothing(lemniscate):
    """The stream is computed before the first packet: the vehicle stays with its commander."""
    acro = get_scenario("acrobatic").make_reference()      # 57 m/s^2 in the loop: beyond int16 mm/s^2
    for ref, err, match in [(FailingReference(lemniscate, 0.3), RuntimeError, "reference failed"),
                            (acro, cfi.SetpointRangeError, r"a_W\[2\]")]:
        clk = SimClock()
        commander, link = captured_commander(clk.clock)
        with pytest.raises(err, match=match):
            cfi.FullStateStreamer(commander, ref, clock=clk.clock, sleep=clk.sleep).run()
        assert link.packets == []


def test_a_value_beyond_the_int16_field_is_refused_by_name_and_nothing_is_sent_for_it():
    acro = get_scenario("acrobatic").make_reference()      # 57 m/s^2 in the loop: beyond int16 mm/s^2
    commander, link = captured_commander()
    sp, _ = cfi.full_state_setpoint(acro, 0.0)
    assert abs(sp.a_W[2]) > 32.767
    with pytest.raises(cfi.SetpointRangeError, match=r"a_W\[2\]"):
        cfi.send_full_state(commander, sp)
    assert link.packets == []


def test_bad_streamer_settings_are_refused_by_name(lemniscate):
    commander, _ = captured_commander()
    with pytest.raises(ValueError, match="rate_hz"):
        cfi.FullStateStreamer(commander, lemniscate, rate_hz=0.0)
    with pytest.raises(ValueError, match="on_end"):
        cfi.FullStateStreamer(commander, lemniscate, on_end="land")
    with pytest.raises(ValueError, match="t_final"):
        cfi.FullStateStreamer(commander, lemniscate, t_final=float("nan"))


@pytest.mark.parametrize("argv, needle", [
    (["fly-crazyflie", "--uri", "radio://0/80/2M/E7E7E7E7E7", "nope"], "unknown scenario 'nope'"),
    (["fly-crazyflie", "--uri", "bluetooth://x", "lemniscate"], "--uri 'bluetooth://x'"),
    (["fly-crazyflie", "--uri", "radio://0/80/2M/E7E7E7E7E7", "attitude"], "tracks an attitude"),
    (["fly-crazyflie", "--uri", "radio://0/80/2M/E7E7E7E7E7", "lemniscate", "--on-end", "land"], "--on-end 'land'"),
    (["fly-crazyflie", "--uri", "radio://0/80/2M/E7E7E7E7E7", "lemniscate", "--t-final", "nan"], "--t-final nan"),
    (["fly-crazyflie", "lemniscate"], "--uri"),
])
def test_fly_crazyflie_refuses_bad_input_in_one_line_with_status_2(argv, needle, capsys):
    from quadmpc.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_fly_refuses_bad_settings_before_it_connects(lemniscate, monkeypatch):
    import cflib.crtp
    monkeypatch.setattr(cflib.crtp, "init_drivers", lambda *a, **k: pytest.fail("fly tried to connect"))
    with pytest.raises(ValueError, match="rate_hz"):
        cfi.fly("radio://0/80/2M/E7E7E7E7E7", lemniscate, rate_hz=-1.0)
