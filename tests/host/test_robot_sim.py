"""Kinematic UR10 simulator and the ur_rtde adapter (with a fake ur_rtde)."""

import builtins
import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.robot import HOME_Q, ProtectiveStopError, RobotError, SimRobot
from cohaptics.robot.kinematics import UR10, UR10E, fk, jacobian, scale_joint_speeds
from cohaptics.robot.rtde import LinkPolicy, URRTDEBackend, load_ur_rtde


def test_initial_state_matches_fk():
    r = SimRobot()
    s = r.read_state()
    np.testing.assert_array_equal(s.q, HOME_Q)
    np.testing.assert_allclose(s.tcp_pose, fk(UR10, HOME_Q))
    assert not np.any(s.qd) and not np.any(s.tcp_velocity)
    assert s.t == 0.0 and not s.free_drive and not s.protective_stop


def test_state_is_a_complete_robot_state():
    # read_state builds its RobotState without the dataclass __init__: it
    # must carry every field, equal to what the regular constructor gives,
    # and stay frozen. Fails if RobotState grows a field or a __post_init__.
    import dataclasses

    from cohaptics.robot.base import RobotState

    assert "__post_init__" not in vars(RobotState)
    r = SimRobot(UR10E)
    r.speedj(np.array([0.1, -0.05, 0.02, 0.0, 0.03, -0.1]), 0.01)
    moving = r.read_state()
    r.trigger_protective_stop("bump")
    for s in (SimRobot().read_state(), moving, r.read_state()):
        ref = RobotState.from_joints(s.kinematics, s.q, s.qd, s.t, free_drive=s.free_drive,
                                     protective_stop=s.protective_stop, info=dict(s.info))
        assert set(vars(s)) == {f.name for f in dataclasses.fields(RobotState)}
        for f in dataclasses.fields(RobotState):
            a, b = getattr(s, f.name), getattr(ref, f.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b, err_msg=f.name)
            else:
                assert a == b, f.name
        with pytest.raises(dataclasses.FrozenInstanceError):
            s.t = 1.0
    assert r.read_state().info == {"protective_stop_reason": "bump"} and r.read_state().protective_stop


def test_integrates_joint_speeds_and_reports_velocity():
    r = SimRobot(UR10E)
    qd = np.array([0.1, -0.05, 0.02, 0.0, 0.03, -0.1])
    for _ in range(100):
        r.speedj(qd, 0.01)
    s = r.read_state()
    np.testing.assert_allclose(s.q, HOME_Q + qd * 1.0, atol=1e-12)
    np.testing.assert_allclose(s.qd, qd)
    np.testing.assert_allclose(s.tcp_velocity, jacobian(UR10E, s.q) @ qd)
    assert s.t == pytest.approx(1.0)


def test_speed_limits_scale_whole_vector():
    r = SimRobot()
    qd = np.array([10.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # joint 1 far over 120 deg/s
    r.speedj(qd, 0.01)
    s = r.read_state()
    lim = UR10.qd_max_array
    assert np.all(np.abs(s.qd) <= lim + 1e-15)
    assert s.qd[0] == pytest.approx(lim[0])
    assert s.qd[2] / s.qd[0] == pytest.approx(0.1)  # direction kept


def test_acceleration_limit_ramps():
    r = SimRobot(joint_accel=1.0)
    r.speedj(np.array([0.5, 0, 0, 0, 0, 0]), 0.1)
    assert r.read_state().qd[0] == pytest.approx(0.1)
    for _ in range(10):
        r.speedj(np.array([0.5, 0, 0, 0, 0, 0]), 0.1)
    assert r.read_state().qd[0] == pytest.approx(0.5)


def test_deterministic_and_dt_driven():
    def run():
        r = SimRobot()
        for k in range(50):
            r.speedj(np.sin(np.arange(6) + k * 0.1) * 0.3, 0.004 + 0.001 * (k % 3))
        return r.read_state()

    a, b = run(), run()
    np.testing.assert_array_equal(a.q, b.q)
    assert a.t == b.t


def test_position_limit_stops_joint():
    q0 = HOME_Q.copy()
    q0[5] = 2 * math.pi - 0.001
    r = SimRobot(q0=q0)
    r.speedj(np.array([0, 0, 0, 0, 0, 1.0]), 0.01)
    s = r.read_state()
    assert s.q[5] == pytest.approx(2 * math.pi)
    assert s.qd[5] == 0.0 and r.limit_hits == 1


def test_free_drive_blocks_speedj_and_allows_guiding():
    r = SimRobot()
    r.speedj(np.full(6, 0.1), 0.01)
    r.free_drive(True)
    assert r.read_state().free_drive and not np.any(r.read_state().qd)
    with pytest.raises(RobotError, match="free drive"):
        r.speedj(np.zeros(6), 0.01)
    q_before = r.q
    r.guide(np.array([0.2, 0, 0, 0, 0, 0]), 0.1)
    assert r.q[0] == pytest.approx(q_before[0] + 0.02)
    r.free_drive(False)
    r.speedj(np.zeros(6), 0.01)
    with pytest.raises(RobotError, match="needs free drive"):
        r.guide(np.zeros(6), 0.01)


def test_protective_stop():
    r = SimRobot()
    r.trigger_protective_stop("test collision")
    s = r.read_state()
    assert s.protective_stop and "test collision" in s.info["protective_stop_reason"]
    with pytest.raises(ProtectiveStopError, match="protective stop"):
        r.speedj(np.zeros(6), 0.01)
    r.clear_protective_stop()
    r.speedj(np.zeros(6), 0.01)


@pytest.mark.parametrize("qd,dt", [(np.full(6, np.nan), 0.01), (np.zeros(5), 0.01), (np.zeros(6), 0.0),
                                   (np.zeros(6), float("nan")), (np.zeros(6), -1.0)])
def test_bad_commands_rejected_without_moving(qd, dt):
    r = SimRobot()
    with pytest.raises(RobotError):
        r.speedj(qd, dt)
    np.testing.assert_array_equal(r.q, HOME_Q)
    assert r.t == 0.0


def _reference_step(q, qd_cmd, dt, model=UR10):
    """One speedj step as the plain numpy formulation: scale the whole vector
    into the speed limits, integrate, stop the joints at a position limit."""
    qmin, qmax = np.array(model.q_min), np.array(model.q_max)
    qd, _ = scale_joint_speeds(qd_cmd, model.qd_max_array)
    qn = q + qd * dt
    hit = (qn < qmin) | (qn > qmax)
    if np.any(hit):
        qn = np.clip(qn, qmin, qmax)
        qd = np.where(hit, 0.0, qd)
    return qn, qd, bool(np.any(hit))


_LIM = UR10.qd_max_array
# per joint: a plain speed, or one exactly at / one ulp over / well over its limit
_SPEED = st.one_of(st.floats(-4.0, 4.0), st.sampled_from(["at", "-at", "ulp", "-ulp", "over"]))


def _speeds(draw):
    out = []
    for v, lim in zip(draw, _LIM):
        if isinstance(v, float):
            out.append(v)
        else:
            sign = -1.0 if v.startswith("-") else 1.0
            mag = {"at": lim, "ulp": np.nextafter(lim, np.inf), "over": 3.0 * lim}[v.lstrip("-")]
            out.append(sign * mag)
    return np.array(out)


@settings(max_examples=150, deadline=None)
@given(st.lists(_SPEED, min_size=6, max_size=6), st.lists(st.floats(0.0, 0.3), min_size=6, max_size=6),
       st.sampled_from([0.001, 0.01, 0.05]))
def test_speedj_equals_the_plain_formulation(speeds, margin, dt):
    # The simulator checks the limits on floats and skips the numpy work when
    # nothing is at a limit: the result must be the plain formulation's,
    # bit for bit, also at the limits and one ulp over them. Joints start
    # ``margin`` inside a position limit (upper for even, lower for odd ones).
    qd_cmd = _speeds(speeds)
    q0 = np.array([(2 * math.pi - m) if j % 2 == 0 else (-2 * math.pi + m) for j, m in enumerate(margin)])
    r = SimRobot(q0=q0)
    q_ref, qd_ref, hit = _reference_step(q0, qd_cmd, dt)
    r.speedj(qd_cmd, dt)
    s = r.read_state()
    np.testing.assert_array_equal(s.q, q_ref)
    np.testing.assert_array_equal(s.qd, qd_ref)
    assert r.limit_hits == int(hit)
    assert np.all(np.abs(s.qd) <= _LIM)


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_non_finite_speed_in_any_joint_rejected(bad):
    for j in range(6):
        r = SimRobot()
        qd = np.full(6, 0.01)
        qd[j] = bad
        with pytest.raises(RobotError, match="finite"):
            r.speedj(qd, 0.01)
        np.testing.assert_array_equal(r.q, HOME_Q)
        assert r.commands == 0


def test_apply_transitions():
    r = SimRobot()
    r.apply(np.full(6, 0.1), 0.01)
    assert np.any(r.read_state().qd)
    r.apply(np.zeros(6), 0.01, free_drive=True)
    assert r.in_free_drive and not np.any(r.read_state().qd)
    r.apply(np.full(6, 0.1), 0.01)  # leaves free drive, then moves
    assert not r.in_free_drive and np.any(r.read_state().qd)
    r.apply(np.full(6, 0.1), 0.01, free_drive=True, stop=True)  # stop wins
    assert not r.in_free_drive and not np.any(r.read_state().qd)


def test_close_is_idempotent_and_final():
    with SimRobot() as r:
        r.speedj(np.full(6, 0.1), 0.01)
    r.close()
    with pytest.raises(RobotError, match="closed"):
        r.speedj(np.zeros(6), 0.01)


# --- ur_rtde adapter ---------------------------------------------------------------


class FakeRTDEReceive:
    """Stands in for rtde_receive.RTDEReceiveInterface (no network)."""

    def __init__(self, host):
        self.host = host
        self.q = list(HOME_Q)
        self.qd = [0.0] * 6
        self.protective = False
        self.estop = False
        self.disconnected = False

    def getActualQ(self):
        return list(self.q)

    def getActualQd(self):
        return list(self.qd)

    def getTimestamp(self):
        return 12.5

    def isProtectiveStopped(self):
        return self.protective

    def isEmergencyStopped(self):
        return self.estop

    def getSafetyMode(self):
        return 3 if self.protective else 1

    def getRobotMode(self):
        return 7

    def isConnected(self):
        return not self.disconnected

    def getRuntimeState(self):
        return 2  # playing

    def disconnect(self):
        self.disconnected = True


class FakeRTDEControl:
    """Stands in for rtde_control.RTDEControlInterface; records every call."""

    def __init__(self, host):
        self.host = host
        self.calls = []
        self.accept = True

    def _rec(self, *c):
        self.calls.append(c)
        return self.accept

    def setWatchdog(self, hz):
        return self._rec("setWatchdog", hz)

    def kickWatchdog(self):
        return self._rec("kickWatchdog")

    def speedJ(self, qd, a, t):
        return self._rec("speedJ", tuple(qd), a, t)

    def speedStop(self, a=10.0):
        return self._rec("speedStop", a)

    def teachMode(self):
        return self._rec("teachMode")

    def endTeachMode(self):
        return self._rec("endTeachMode")

    def stopScript(self):
        self._rec("stopScript")

    def isConnected(self):
        return "disconnect" not in self.names()

    def disconnect(self):
        self._rec("disconnect")

    def names(self):
        return [c[0] for c in self.calls]


@pytest.fixture
def fake_robot():
    made = {}

    def ctrl(host):
        made["c"] = FakeRTDEControl(host)
        return made["c"]

    def recv(host):
        made["r"] = FakeRTDEReceive(host)
        return made["r"]

    # The fake's controller clock stands still at 12.5 s, and so does the
    # host clock the state age is measured on (tests/robot checks the age
    # against the real library and a stalling stream).
    b = URRTDEBackend("10.0.0.2", control_factory=ctrl, receive_factory=recv, link=LinkPolicy(clock=lambda: 12.5))
    return b, made["c"], made["r"]


def test_rtde_missing_gives_one_line_install_hint(monkeypatch):
    real_import = builtins.__import__

    def no_rtde(name, *a, **kw):
        if name in ("rtde_control", "rtde_receive"):
            raise ImportError("No module named %r" % name, name=name)
        return real_import(name, *a, **kw)

    monkeypatch.delitem(sys.modules, "rtde_control", raising=False)
    monkeypatch.delitem(sys.modules, "rtde_receive", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_rtde)
    with pytest.raises(RobotError) as ei:
        load_ur_rtde()
    msg = str(ei.value)
    assert "pip install 'cohaptics[ur]'" in msg and "\n" not in msg
    with pytest.raises(RobotError, match=r"pip install 'cohaptics\[ur\]'"):
        URRTDEBackend("10.0.0.2")


def test_rtde_first_kick_sets_watchdog(fake_robot):
    b, c, r = fake_robot
    assert c.calls == []  # connecting arms nothing: the loop may start much later
    b.kick_watchdog()
    b.kick_watchdog()
    assert c.calls == [("setWatchdog", 5.0), ("kickWatchdog",), ("kickWatchdog",)]


def test_rtde_read_state(fake_robot):
    b, c, r = fake_robot
    r.qd = [0.1, 0, 0, 0, 0, 0]
    s = b.read_state()
    np.testing.assert_allclose(s.tcp_pose, fk(UR10, HOME_Q))
    np.testing.assert_allclose(s.tcp_velocity, jacobian(UR10, HOME_Q) @ np.array(r.qd))
    assert s.t == 12.5 and not s.protective_stop
    r.protective = True
    assert b.read_state().protective_stop


def test_rtde_speedj_kicks_and_clamps(fake_robot):
    b, c, r = fake_robot
    b.speedj(np.array([5.0, 0, 0, 0, 0, 0]), 0.01)
    assert c.names()[-2:] == ["kickWatchdog", "speedJ"]
    _, qd, a, t = c.calls[-1]
    assert qd[0] == pytest.approx(UR10.qd_max[0]) and t == 0.01 and a == b.speedj_accel


def test_rtde_apply_kicks_every_cycle_in_every_branch(fake_robot):
    b, c, r = fake_robot
    for fd, stop in [(False, False), (True, False), (True, False), (False, True), (False, False)]:
        n = c.names().count("kickWatchdog")
        b.apply(np.zeros(6), 0.01, free_drive=fd, stop=stop)
        assert c.names().count("kickWatchdog") > n


def test_rtde_free_drive_sequence(fake_robot):
    b, c, r = fake_robot
    b.apply(np.zeros(6), 0.01, free_drive=True)
    assert c.names()[-2:] == ["speedStop", "teachMode"] and b.in_free_drive
    b.apply(np.zeros(6), 0.01, free_drive=True)  # staying: no new teachMode
    assert c.names().count("teachMode") == 1
    b.apply(np.full(6, 0.01), 0.01)
    assert c.names()[-3:] == ["endTeachMode", "kickWatchdog", "speedJ"] and not b.in_free_drive


def test_rtde_protective_stop_detected(fake_robot):
    b, c, r = fake_robot
    r.protective = True
    with pytest.raises(ProtectiveStopError, match="protective stop"):
        b.speedj(np.zeros(6), 0.01)
    assert "speedJ" not in c.names()
    r.protective, r.estop = False, True
    with pytest.raises(ProtectiveStopError, match="emergency"):
        b.speedj(np.zeros(6), 0.01)


def test_rtde_rejected_speedj(fake_robot):
    b, c, r = fake_robot
    c.accept = False
    with pytest.raises(RobotError):
        b.speedj(np.zeros(6), 0.01)


def test_rtde_close_stops_everything_even_on_errors(fake_robot):
    b, c, r = fake_robot
    b.free_drive(True)

    def boom(*a):
        raise RuntimeError("socket closed\nlong trace")

    c.stopScript = boom
    b.close()
    names = c.names()
    assert names[-3:] == ["speedStop", "endTeachMode", "disconnect"]
    assert r.disconnected
    assert b.close_errors == ["boom: socket closed"]
    b.close()  # idempotent
    with pytest.raises(RobotError, match="closed"):
        b.speedj(np.zeros(6), 0.01)


def test_rtde_connection_failure_is_one_line():
    def bad(host):
        raise RuntimeError("One of the RTDE input registers are already in use!\nmore")

    with pytest.raises(RobotError) as ei:
        URRTDEBackend("10.0.0.9", control_factory=bad, receive_factory=FakeRTDEReceive)
    assert "10.0.0.9" in str(ei.value) and "\n" not in str(ei.value)


def test_speedj_keeps_its_own_copy_of_the_command():
    # A caller reusing its buffer (here: poisoning it) after speedj must not
    # change what the simulated robot keeps integrating.
    r = SimRobot()
    cmd = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    r.speedj(cmd, 0.01)
    cmd[1] = math.nan
    r.advance(0.01)
    st = r.read_state()
    assert np.all(np.isfinite(st.q)) and np.all(np.isfinite(st.qd))


def test_after_apply_sends_nothing_to_a_real_arm(fake_robot):
    """The live loop's per-cycle hook: a real arm's time runs by itself, so
    after_apply sends the robot nothing (the simulator's override is tested
    in test_live)."""
    b, c, r = fake_robot
    b.apply(np.zeros(6), 0.01, stop=True)
    n = len(c.calls)
    b.after_apply(0.01)
    assert len(c.calls) == n
