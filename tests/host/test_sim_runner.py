"""The simulation loop: robot task geometry, via-point tracking, seeds,
and the firmware in the loop (frames through the protocol, actuator trace
against the renderer's commands, the worker fed with what was rendered)."""

import io

import numpy as np
import pytest

import cohaptics_protocol as P
from cohaptics.robot import SimRobot
from cohaptics.sim.metrics import collab_metrics, path_length
from cohaptics.sim.runner import DT, InProcessDevice, Progress, run_exp1, run_exp2, run_exp3
from cohaptics.sim.scenarios import (
    TOOL_DOWN,
    CollabCell,
    Exp1Scenario,
    Exp2Scenario,
    Exp3Scenario,
    collab_waypoints,
    ik_pose,
    path_of_waypoints,
)
from recyglide.fivebar import ServoMap

SHORT3 = Exp3Scenario(objects=1)


def test_ik_pose_reaches_the_home_pose():
    kin = SimRobot().kinematics
    x = np.array(CollabCell().home)
    q = ik_pose(kin, x, TOOL_DOWN)
    T = kin.fk(q)
    np.testing.assert_allclose(T[:3, 3], x, atol=1e-6)
    np.testing.assert_allclose(T[:3, :3], TOOL_DOWN, atol=1e-6)


def test_task_plan_is_four_pick_and_place_trajectories_of_paper_length():
    cell = CollabCell()
    wps = collab_waypoints(cell)
    assert sorted({w.label for w in wps}) == [1, 2, 3, 4]
    assert sum(1 for w in wps if w.name.startswith("grip")) == 4
    assert sum(1 for w in wps if w.name.startswith("release")) == 4
    L = path_of_waypoints(cell.home, wps)
    assert 15.0 < L < 21.0  # same order as the paper's 19.37 m
    with pytest.raises(ValueError):
        collab_waypoints(cell, objects=5)


def test_no_worker_run_tracks_the_plan_at_the_paper_speed():
    tr = run_exp3("none", 0, SHORT3)
    assert tr.completed and tr.device_errors == 0
    wps = collab_waypoints(SHORT3.cell, 1)
    plan = path_of_waypoints(SHORT3.cell.home, wps)
    L = path_length(tr.tcp)
    assert plan - 0.15 < L < plan + 0.05  # straight segments, corners blended
    v = np.linalg.norm(np.diff(tr.tcp, axis=0), axis=1) / DT
    assert v.max() <= 0.2 * 1.01 + 1e-9  # paper: max TCP speed 0.2 m/s
    assert v.max() > 0.19
    assert set(np.unique(tr.branch)) == {0}
    # every stop point was reached (grip / release / home) within 1 cm
    for w in wps:
        if w.stop:
            assert np.min(np.linalg.norm(tr.tcp - np.asarray(w.position), axis=1)) < 0.01
    assert np.all(np.isinf(tr.d)) and np.all(tr.sp_pos_mm == 0)


def test_same_seed_identical_metrics_and_traces():
    a = run_exp3("with", 11, SHORT3)
    b = run_exp3("with", 11, SHORT3)
    c = run_exp3("with", 12, SHORT3)
    for nm in ("t", "tcp", "hand", "d", "branch", "r_pos_mm", "r_m1"):
        np.testing.assert_array_equal(getattr(a, nm), getattr(b, nm))
    la, lb = a.log(10), b.log(10)
    ma = collab_metrics(la["t"], la["tcp"], la["d"], la["branch"], d_at=0.3, task_time=a.task_time)
    mb = collab_metrics(lb["t"], lb["tcp"], lb["d"], lb["branch"], d_at=0.3, task_time=b.task_time)
    assert ma == pytest.approx(mb, nan_ok=True)
    assert not np.array_equal(a.hand, c.hand)


class RecordingDevice(InProcessDevice):
    """The in-process emulator, keeping every frame handed to the firmware."""

    def __init__(self):
        super().__init__(trace=True)
        self.sent = []

    def send(self, frame):
        self.sent.append(bytes(frame))
        super().send(frame)


def _expected_duty(intensity, threshold=20):
    # the firmware's motor start threshold (config default 20 %): 0 stays 0,
    # an intensity below it is raised to it, others are the duty itself
    return 0 if intensity <= 0 else max(intensity, threshold)


MODE_INTENSITY = {P.SLOT_SLIDE: (0, 0), P.SLOT_NEAR: (40, 0), P.SLOT_CRITICAL: (70, 70), P.VIB_OFF: (0, 0)}


@pytest.mark.parametrize("which", ["exp3", "exp2"])
def test_device_actuator_trace_matches_renderer_commands(which):
    dev = RecordingDevice()
    if which == "exp3":
        tr = run_exp3("without", 0, SHORT3, device=dev)
    else:
        tr = run_exp2("with", 0, Exp2Scenario(), device=dev)
    n = tr.n
    assert len(dev.sent) == n == tr.frames_sent and dev.errors == [] and tr.device_errors == 0
    # 1. the frames are the protocol's SETPOINT encoding of the renderer's commands
    dec = [P.decode_command(f) for f in dev.sent]
    assert all(op == P.OP_SETPOINT for op, _, _ in dec)
    assert [s for _, s, _ in dec] == [k & 0xFF for k in range(n)]
    pos = np.array([a[0] for _, _, a in dec])
    depth = np.array([a[1] for _, _, a in dec])
    vib = np.array([a[2] for _, _, a in dec])
    np.testing.assert_array_equal(pos, np.clip(np.rint(tr.sp_pos_mm * 100), 0, P.POS_MAX))
    np.testing.assert_array_equal(depth, np.clip(np.rint(tr.sp_depth_mm * 10), 0, P.DEPTH_MAX))
    np.testing.assert_array_equal(vib, np.where(tr.sp_slot == 0, P.VIB_OFF, tr.sp_slot))
    assert {P.SLOT_NEAR} <= set(vib.tolist())  # the avoidance mode was rendered
    # 2. the servo pulses the firmware wrote follow the commanded contact
    #    (task-space motion, PROTOCOL.md Motion), checked physically through
    #    an independent servo map, tick by tick: no servo faster than the
    #    joint limit, the contact inside the envelope's box, and where a
    #    setpoint was held long enough, the contact there
    sm = ServoMap(None)
    defaults = {r[0]: r[4] for r in P.CONFIG_KEYS}
    joint = min(defaults[P.CFG_SLEW_DEG_S], 60000 // defaults[P.CFG_SERVO_MS_PER_60])
    step = sm.max_step_ns(joint, 1) * 10  # deg/s -> ns per 10 ms tick
    s0 = dev.emu.servo_trace(0)
    s1 = dev.emu.servo_trace(1)
    m0 = dev.emu.motor_trace(0)
    m1 = dev.emu.motor_trace(1)
    assert len(s0) == len(s1) == len(m0) == len(m1) == n + 1  # boot tick + one per step
    np.testing.assert_array_equal(s0[:, 0], np.arange(n + 1) * 10)
    p = np.array([s0[0, 1], s1[0, 1]])
    home = [0, 0]
    sm.home(home)
    np.testing.assert_array_equal(p, home)
    held = 0
    for k in range(n):
        q = (int(s0[k + 1, 1]), int(s1[k + 1, 1]))
        assert max(abs(q[0] - p[0]), abs(q[1] - p[1])) <= step, "a servo too fast at tick %d" % (k + 1)
        p = q
        c = sm.contact_from_pulses(q[0], q[1])
        lift = defaults[P.CFG_HOME_LIFT] / 1000.0
        assert -0.05 <= c[0] <= 75.05 and -lift - 0.05 <= c[1] <= 4.3, "contact %r at tick %d" % (c, k + 1)
        held = held + 1 if k and (pos[k], depth[k]) == (pos[k - 1], depth[k - 1]) else 0
        if held >= 100:  # 1 s on one setpoint: the contact is there
            assert c == pytest.approx((pos[k] / 100.0, depth[k] / 10.0), abs=0.1), "tick %d" % (k + 1)
        a, b = MODE_INTENSITY[int(vib[k])]
        assert (m0[k + 1, 1], m1[k + 1, 1]) == (_expected_duty(a), _expected_duty(b)), "motors at tick %d" % (k + 1)
    # 3. the worker was fed with what the actuators did: contact from the pulses
    for k in range(0, n, 37):
        c = sm.contact_from_pulses(int(s0[k + 1, 1]), int(s1[k + 1, 1]))
        assert tr.r_pos_mm[k] == pytest.approx(c[0], abs=1e-9)
        assert tr.r_depth_mm[k] == pytest.approx(c[1], abs=1e-9)
        assert (tr.r_m1[k], tr.r_m2[k]) == (m0[k + 1, 1], m1[k + 1, 1])


def test_without_feedback_the_rendering_does_not_move_the_hand():
    # Paired runs share the worker's task schedule; with the tactile channel
    # off, what the device renders cannot change the hand (only the late
    # visual notice can), so the hand is identical with a device that
    # renders nothing.
    class Numb(InProcessDevice):
        def rendered(self):
            from cohaptics.sim.worker import Percept

            return Percept()

    a = run_exp3("without", 4, SHORT3)
    b = run_exp3("without", 4, SHORT3, device=Numb())
    np.testing.assert_array_equal(a.hand, b.hand)


def test_exp2_static_hand_is_passed_around_and_feedback_shortens_the_path():
    scn = Exp2Scenario()
    ref = run_exp2("none", 0, scn)
    st = run_exp2("static", 0, scn)
    wi = run_exp2("with", 0, scn)
    assert ref.completed and st.completed and wi.completed
    hand = scn.hand
    assert np.allclose(st.hand, hand, atol=0.01)  # held static (tracker noise only)
    assert np.nanmin(st.d) > 0.10  # no collision, not even free drive
    assert path_length(st.tcp) > path_length(ref.tcp) + 0.02  # it had to go around
    assert path_length(wi.tcp) < path_length(st.tcp)  # paper: shorter with feedback


def test_exp1_distance_grows_with_the_rendering_range():
    scn = Exp1Scenario(duration=40.0)
    med = []
    for d_sr in scn.ranges:
        tr = run_exp1(d_sr, 0, scn)
        assert tr.device_errors == 0 and tr.frames_sent == tr.n
        assert np.all(tr.sp_slot == P.SLOT_SLIDE)  # experiment 1: slide only
        med.append(np.median(tr.log(10)["d"]))
    assert all(a < b for a, b in zip(med[:-1], med[1:]))


def test_progress_bar_writes_to_its_stream():
    buf = io.StringIO()
    bar = Progress(100.0, "x", stream=buf)
    for s in range(0, 100, 5):
        bar.update(float(s), "t=%d" % s)
    bar.finish_run(100.0)
    bar.close()
    out = buf.getvalue()
    assert "100%" in out and "[" in out and out.count("\n") >= 5


_FIELDS = ("t", "tcp", "hand", "d", "branch", "label", "sp_pos_mm", "sp_depth_mm", "sp_slot",
           "r_pos_mm", "r_depth_mm", "r_m1", "r_m2")


def test_tracker_noise_block_size_does_not_change_the_run(monkeypatch):
    # The loop draws the tracker noise NOISE_BLOCK steps at a time; the run
    # must not depend on that block size (the generator fills row by row).
    import cohaptics.sim.runner as runner

    a = run_exp3("with", 3, SHORT3)
    monkeypatch.setattr(runner, "NOISE_BLOCK", 7)
    b = run_exp3("with", 3, SHORT3)
    for nm in _FIELDS:
        np.testing.assert_array_equal(getattr(a, nm), getattr(b, nm), err_msg=nm)
    assert a.info == b.info and a.task_time == b.task_time


def test_trace_columns_shapes_and_types():
    tr = run_exp3("none", 0, SHORT3)
    w = run_exp3("with", 0, SHORT3)
    for t in (tr, w):
        n = t.n
        assert n > 100 and t.t.shape == (n,) and t.tcp.shape == t.hand.shape == (n, 3)
        np.testing.assert_allclose(t.t, np.arange(n) * DT, rtol=0, atol=1e-12)
        assert t.branch.dtype == np.int8 and t.label.dtype == np.int8 and t.sp_slot.dtype == np.int16
        for nm in ("t", "tcp", "hand", "d", "sp_pos_mm", "sp_depth_mm", "r_pos_mm", "r_depth_mm", "r_m1", "r_m2"):
            assert getattr(t, nm).dtype == np.float64, nm
        assert set(np.unique(t.label)) <= {0, 1}
    assert np.all(np.isnan(tr.hand)) and np.all(np.isinf(tr.d))  # no worker: no hand, nothing near
    assert np.all(np.isfinite(w.hand)) and np.all(np.isfinite(w.d))
    # the hand recorded at step k is the one the tracker saw then: 1 mm noise
    assert np.max(np.abs(np.linalg.norm(w.tcp - w.hand, axis=1) - w.d)) < 0.01


def test_rendered_follows_pulses_motors_and_servo_map():
    # rendered() hands back the same record while nothing moved; it must
    # still follow every change of the pulses, the motor duties and the
    # servo map (a config change replaces it).
    from cohaptics.emu import EmulatedRecyGlide

    emu = EmulatedRecyGlide()

    def fresh():
        dev = emu.device
        c = dev.servos.contact_from_pulses(dev.pulse[0], dev.pulse[1])
        return (c[0], c[1], emu.hal.motor_pct[0], emu.hal.motor_pct[1])

    emu.handle(P.encode_setpoint(1, 3000, 20, P.VIB_OFF))
    emu.advance(300)
    r = emu.rendered()
    assert tuple(r) == fresh() and emu.rendered() is r
    emu.handle(P.encode_setpoint(2, 5000, 20, P.VIB_OFF))
    emu.advance(10)  # one tick: the pulses slew
    r2 = emu.rendered()
    assert tuple(r2) == fresh() and r2.position_mm != r.position_mm
    emu.advance(290)  # there (within the 500 ms link timeout)
    at_rest = emu.rendered()
    emu.handle(P.encode_setpoint(3, 5000, 20, P.SLOT_CRITICAL))
    emu.advance(10)  # the same pulses, the motors start
    r3 = emu.rendered()
    assert r3[:2] == at_rest[:2]
    assert tuple(r3) == fresh() and r3.m1 > 0 and r3.m2 > 0
    pulses = tuple(emu.device.pulse)
    reply = emu.handle(P.encode_command(P.OP_SET_CONFIG, 4, P.CFG_S1_TRIM, 50))  # a new servo map, built in slices
    assert P.decode_event(reply)["event"] != "error"
    assert tuple(emu.device.pulse) == pulses
    old = emu.device.servos
    while emu.device.servos is old:
        emu.handle(P.encode_command(P.OP_HEARTBEAT, 5))
        emu.advance(10)
    r4 = emu.rendered()
    assert tuple(r4) == fresh() and r4.position_mm != r3.position_mm
    # the runner's Percept follows the same way
    dev = InProcessDevice()
    dev.send(P.encode_setpoint(0, 4000, 20, P.VIB_OFF))
    dev.advance(450)
    p1 = dev.rendered()
    assert dev.rendered() is p1 and p1.position_mm == pytest.approx(40.0, abs=0.5)
    dev.send(P.encode_setpoint(1, 1000, 20, P.VIB_OFF))
    dev.advance(10)
    assert dev.rendered().position_mm < p1.position_mm
