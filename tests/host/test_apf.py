"""APF controller: branches, hysteresis, classification, safety properties,
and closed-loop runs against the kinematic UR10 simulator."""

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cohaptics.control import APFConfig, APFController, Branch, ControllerState, Goal, HandSample, apf_step
from cohaptics.errors import ConfigError
from cohaptics.robot import HOME_Q, Kinematics, RobotState, SimRobot, UR10
from cohaptics.robot.kinematics import jacobian, orientation_error

KIN = Kinematics(UR10)
CFG = APFConfig()
DT = 0.01
X0 = KIN.fk(HOME_Q)[:3, 3]
FAR = X0 + np.array([0.0, 0.0, 5.0])


def state(v=(0.0, 0.0, 0.0), q=HOME_Q):
    """Robot at q whose TCP moves with translational velocity v."""
    J = jacobian(UR10, q)
    qd = np.linalg.solve(J, np.concatenate([np.asarray(v, float), np.zeros(3)]))
    return RobotState.from_joints(KIN, q, qd)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def toward_speed(out, hand):
    """Component of a velocity towards the hand (positive = approaching)."""
    n = unit(hand - out.tcp_position)
    return float(out.v_tcp @ n), float(out.v_pc @ n)


# --- branches -------------------------------------------------------------------


def test_position_branch_when_far():
    c = APFController(CFG.replace(a_max=0.0), KIN)
    goal = X0 + [0.3, 0.1, 0.0]
    out = c.step(state(), FAR, Goal(goal), DT)
    assert out.branch is Branch.POSITION and not out.free_drive
    e = goal - X0
    np.testing.assert_allclose(out.v_pc, CFG.k_pc1 * np.tanh(CFG.k_pc2 * e) * min(1, CFG.v_max / np.linalg.norm(CFG.k_pc1 * np.tanh(CFG.k_pc2 * e))))
    np.testing.assert_allclose(out.v_tcp, out.v_pc)
    # the joint speeds realise the Cartesian command
    np.testing.assert_allclose((jacobian(UR10, HOME_Q) @ out.qd)[:3], out.v_tcp, atol=1e-9)
    assert out.d_ro == pytest.approx(5.0)


def test_feed_forward_of_goal_velocity():
    c = APFController(CFG.replace(a_max=0.0), KIN)
    out = c.step(state(), FAR, Goal(X0, velocity=[0.05, 0.0, -0.02]), DT)
    np.testing.assert_allclose(out.v_tcp, [0.05, 0.0, -0.02], atol=1e-12)


def test_radial_saturation_goes_straight():
    c = APFController(CFG.replace(a_max=0.0, pc_saturation="radial"), KIN)
    e = np.array([0.4, 0.1, -0.2])
    out = c.step(state(), FAR, Goal(X0 + e), DT)
    np.testing.assert_allclose(unit(out.v_tcp), unit(e), atol=1e-12)


def test_acceleration_ramp_in_position_branch():
    c = APFController(CFG, KIN)
    out = c.step(state(), FAR, Goal(X0 + [0.5, 0, 0]), DT)
    assert np.linalg.norm(out.v_tcp) == pytest.approx(CFG.a_max * DT)


def test_collision_type_1_and_2():
    c = APFController(CFG, KIN)
    v = np.array([0.0, 0.2, 0.0])
    hand_ahead = X0 + [0.0, 0.2, 0.0]
    out = c.step(state(v), hand_ahead, Goal(X0 + [0, 0.6, 0]), DT)
    assert out.branch is Branch.COLLISION_I and out.obstacle_type == 1
    assert out.theta_c == pytest.approx(0.0, abs=1e-6)
    hand_behind = X0 - [0.0, 0.2, 0.0]
    out = APFController(CFG, KIN).step(state(v), hand_behind, Goal(X0 + [0, 0.6, 0]), DT)
    assert out.branch is Branch.COLLISION_II and out.obstacle_type == 2
    assert out.theta_c == pytest.approx(math.pi, abs=1e-6)
    assert 0.0 < out.weight == pytest.approx(math.exp(-CFG.tau * 0.2))


def test_fdcm_branch_zero_speed_and_free_drive():
    out = APFController(CFG, KIN).step(state([0, 0.2, 0]), X0 + [0, 0.09, 0], Goal(X0 + [0, 0.6, 0]), DT)
    assert out.branch is Branch.FDCM and out.free_drive
    assert not np.any(out.qd) and not np.any(out.v_tcp)


def test_scripted_scenario_reaches_every_branch():
    robot = SimRobot()
    c = APFController(CFG, robot.kinematics)
    goal = Goal(X0 + [0.0, 0.5, 0.0])
    seen = []
    for k in range(400):
        t = k * DT
        x = robot.read_state().tcp_position
        if t < 0.5:
            hand = FAR  # far away
        elif t < 1.0:
            hand = x + [0.0, 0.25, 0.0]  # ahead, on the path: type 1
        elif t < 1.5:
            hand = x + [0.0, -0.25, 0.0]  # behind: type 2
        elif t < 2.0:
            hand = x + [0.0, 0.0, 0.08]  # very close: FDCM
        elif t < 2.5:
            hand = HandSample.invalid("stale: tracker 0.2 s old")
        else:
            hand = FAR
        out = c.step(robot.read_state(), hand, goal, DT)
        robot.apply(out.qd, DT, free_drive=out.free_drive, stop=out.protective_stop)
        if not seen or seen[-1] != out.branch:
            seen.append(out.branch)
    assert seen == [Branch.POSITION, Branch.COLLISION_I, Branch.COLLISION_II, Branch.FDCM,
                    Branch.PROTECTIVE_STOP, Branch.POSITION]


# --- hysteresis --------------------------------------------------------------------


def test_fdcm_hysteresis():
    c = APFController(CFG, KIN)
    goal = Goal(X0)
    n = unit([1.0, 0.5, 0.2])
    script = [
        (0.20, Branch.COLLISION_II),
        (0.1001, Branch.COLLISION_II),
        (0.1 - 1e-9, Branch.FDCM),  # d <= d_ACT enters
        (0.12, Branch.FDCM),
        (0.149, Branch.FDCM),
        (0.15 - 1e-9, Branch.FDCM),  # d <= d_DCT stays
        (0.1501, Branch.COLLISION_II),  # d > d_DCT leaves
        (0.12, Branch.COLLISION_II),  # between thresholds: does not re-enter
        (0.1001, Branch.COLLISION_II),
        (0.0999, Branch.FDCM),
    ]
    for d, expected in script:
        out = c.step(state(), X0 + d * n, goal, DT)
        assert out.branch is expected, (d, out.branch, out.reason)


# --- obstacle classification at the threshold ---------------------------------------------


@pytest.mark.parametrize("classify_with_goal", [False, True])
@pytest.mark.parametrize("angle,expected", [(44.9, Branch.COLLISION_I), (45.1, Branch.COLLISION_II),
                                            (30.0, Branch.COLLISION_I), (90.0, Branch.COLLISION_II)])
def test_type_threshold(angle, expected, classify_with_goal):
    cfg = CFG.replace(classify_with_goal=classify_with_goal)
    u = np.array([0.0, 1.0, 0.0])  # TCP heading
    a = math.radians(angle)
    hand = X0 + 0.2 * (math.cos(a) * u + math.sin(a) * np.array([1.0, 0.0, 0.0]))
    goal = Goal(X0 + 0.3 * u)  # goal straight ahead: v_PC along u as well
    out = APFController(cfg, KIN).step(state(0.2 * u), hand, goal, DT)
    assert out.branch is expected
    assert math.degrees(out.theta_c) == pytest.approx(angle, abs=1e-6)


def test_goal_behind_hand_keeps_type_1_by_default():
    # measured velocity sideways (theta_C = 90 deg) but the goal lies behind the hand
    v = np.array([0.2, 0.0, 0.0])
    hand = X0 + [0.0, 0.2, 0.0]
    goal = Goal(X0 + [0.0, 0.6, 0.0])
    assert APFController(CFG, KIN).step(state(v), hand, goal, DT).branch is Branch.COLLISION_I
    literal = CFG.replace(classify_with_goal=False)
    assert APFController(literal, KIN).step(state(v), hand, goal, DT).branch is Branch.COLLISION_II


def test_theta_c_uses_commanded_heading_at_rest():
    hand = X0 + [0.0, 0.2, 0.0]
    out = APFController(CFG, KIN).step(state(), hand, Goal(X0 + [0, 0.6, 0]), DT)
    assert out.branch is Branch.COLLISION_I and out.theta_c == pytest.approx(0.0, abs=1e-9)
    out = APFController(CFG, KIN).step(state(), hand, Goal(X0), DT)  # no heading at all
    assert out.branch is Branch.COLLISION_II and out.theta_c == pytest.approx(math.pi)


# --- safety properties ------------------------------------------------------------------------

vec = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=300, deadline=None)
@given(dirn=vec, dist=st.floats(CFG.d_act + 1e-4, CFG.d_at - 1e-6), goal=vec, vel=vec, gvel=vec,
       kn=st.floats(0.0, 2.0), kt=st.floats(0.0, 1.0), kb=st.floats(0.0, 2.0), tau=st.floats(0.0, 30.0),
       literal=st.booleans(), radial=st.booleans())
def test_never_approaches_faster_than_position_controller(dirn, dist, goal, vel, gvel, kn, kt, kb, tau,
                                                          literal, radial):
    if np.linalg.norm(dirn) < 1e-3:
        return
    cfg = CFG.replace(k_normal=kn, k_tangential=kt, k_brake=kb, tau=tau, classify_with_goal=not literal,
                      pc_saturation="radial" if radial else "componentwise")
    hand = X0 + dist * unit(dirn)
    out = APFController(cfg, KIN).step(state(0.25 * vel), hand, Goal(X0 + 0.8 * goal, velocity=0.1 * gvel), DT)
    assert out.branch in (Branch.COLLISION_I, Branch.COLLISION_II)
    cmd, pc = toward_speed(out, hand)
    assert cmd <= pc + 1e-12
    assert np.linalg.norm(out.v_tcp) <= cfg.v_max + 1e-12
    assert np.all(np.abs(out.qd) <= UR10.qd_max_array + 1e-12)


@settings(max_examples=200, deadline=None)
@given(pts=st.lists(vec, min_size=1, max_size=5), goal=vec, vel=vec)
def test_speed_cap_and_joint_limits_every_branch(pts, goal, vel):
    hands = X0 + 0.5 * np.array(pts)
    out = APFController(CFG, KIN).step(state(0.25 * vel), hands, Goal(X0 + goal), DT)
    assert np.linalg.norm(out.v_tcp) <= CFG.v_max + 1e-12
    assert np.all(np.abs(out.qd) <= UR10.qd_max_array + 1e-12)
    assert out.nearest == int(np.argmin(np.linalg.norm(hands - X0, axis=1)))


huge = st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False)
huge_vec = st.lists(huge, min_size=3, max_size=3).map(np.array)


@settings(max_examples=300, deadline=None)
@given(pts=st.lists(huge_vec, min_size=1, max_size=12), goal=huge_vec, gvel=huge_vec,
       qd=st.lists(huge, min_size=6, max_size=6))
def test_extreme_finite_input_never_raises_and_never_exceeds_limits(pts, goal, gvel, qd):
    # Finite but absurd values (a tracker glitch, a unit mix-up) must not
    # raise (float ** and math.* overflow where numpy would not) and must
    # still give bounded joint speeds or a stop.
    st_ = RobotState.from_joints(KIN, HOME_Q, np.array(qd))
    out = APFController(CFG, KIN).step(st_, np.array(pts), Goal(goal, velocity=gvel), DT)
    assert np.all(np.isfinite(out.qd))
    assert np.all(np.abs(out.qd) <= UR10.qd_max_array + 1e-12)


# --- several tracked points -------------------------------------------------------------------


def test_nearest_point_sets_branch():
    goal = Goal(X0 + [0, 0.6, 0])
    v = state([0, 0.2, 0])
    near_ahead, far = X0 + [0, 0.2, 0], X0 + [0, 0, 0.5]
    out = APFController(CFG, KIN).step(v, np.array([far, near_ahead]), goal, DT)
    assert out.branch is Branch.COLLISION_I and out.nearest == 1 and out.d_ro == pytest.approx(0.2)
    np.testing.assert_allclose(out.distances, [0.5, 0.2])
    crit = X0 + [0.05, 0, 0.05]
    out = APFController(CFG, KIN).step(v, np.array([near_ahead, far, crit]), goal, DT)
    assert out.branch is Branch.FDCM and out.nearest == 2
    out = APFController(CFG, KIN).step(v, np.array([X0 - [0, 0.2, 0], X0 + [0, 0.25, 0]]), goal, DT)
    assert out.branch is Branch.COLLISION_II and out.nearest == 0  # nearest behind, type 2


def test_every_point_inside_d_at_repels():
    goal = Goal(X0 + [0, 0.6, 0])
    v = state([0, 0.1, 0])
    p1 = X0 + [0, 0.2, 0]
    side = X0 + [0.25, 0.0, 0.0]  # inside d_AT, not the nearest
    outside = X0 + [0.35, 0.0, 0.0]
    one = APFController(CFG, KIN).step(v, p1, goal, DT)
    two = APFController(CFG, KIN).step(v, np.array([p1, side]), goal, DT)
    far = APFController(CFG, KIN).step(v, np.array([p1, outside]), goal, DT)
    n_side = unit(X0 - side)
    assert (two.v_tcp - one.v_tcp) @ n_side > 1e-3  # pushed away from the second point
    np.testing.assert_allclose(far.v_tcp, one.v_tcp)  # a point beyond d_AT does nothing
    assert two.nearest == 0


# --- tracking validity ----------------------------------------------------------------------------


@dataclass
class FakeEstimate:  # shaped like cohaptics.mocap.HandEstimate
    ok: bool
    position: object
    reason: object


@pytest.mark.parametrize("hand,why", [
    (None, "no hand sample"),
    (HandSample.invalid("stale: newest tracker sample is 0.210 s old"), "stale"),
    (np.array([np.nan, 0.0, 0.0]), "non-finite"),
    (np.zeros((0, 3)), "no tracked points"),
    (np.zeros((2, 2)), "shape"),
    (FakeEstimate(False, None, "jump: hand moved 1.2 m"), "jump"),
    (FakeEstimate(True, None, None), "no position"),
])
def test_invalid_tracking_is_protective_stop_in_same_step(hand, why):
    c = APFController(CFG, KIN)
    goal = Goal(X0 + [0, 0.5, 0])
    for _ in range(30):
        out = c.step(state([0, 0.2, 0]), FAR, goal, DT)
    assert out.branch is Branch.POSITION and np.any(out.qd)
    out = c.step(state([0, 0.2, 0]), hand, goal, DT)
    assert out.branch is Branch.PROTECTIVE_STOP and out.protective_stop
    assert not np.any(out.qd) and not np.any(out.v_tcp) and not out.free_drive
    assert why in out.reason and out.reason.startswith("protective stop")
    assert math.isnan(out.d_ro)


def test_valid_estimate_object_is_used():
    out = APFController(CFG, KIN).step(state(), FakeEstimate(True, X0 + [0, 0.2, 0], None), Goal(X0), DT)
    assert out.branch is Branch.COLLISION_II and out.d_ro == pytest.approx(0.2)


def test_empty_cell_only_when_allowed():
    cfg = CFG.replace(allow_empty=True)
    out = APFController(cfg, KIN).step(state(), np.zeros((0, 3)), Goal(X0 + [0.1, 0, 0]), DT)
    assert out.branch is Branch.POSITION and out.d_ro == math.inf


def test_recovery_after_protective_stop():
    c = APFController(CFG, KIN)
    goal = Goal(X0 + [0, 0.5, 0])
    c.step(state(), None, goal, DT)
    out = c.step(state(), FAR, goal, DT)
    assert out.branch is Branch.POSITION
    # the ramp restarts from rest
    assert np.linalg.norm(out.v_tcp) == pytest.approx(CFG.a_max * DT)


def test_release_hold_off():
    c = APFController(CFG.replace(protective_release_s=0.05), KIN)
    goal = Goal(X0 + [0, 0.5, 0])
    c.step(state(), None, goal, DT)
    branches = [c.step(state(), FAR, goal, DT).branch for _ in range(7)]
    assert branches[:4] == [Branch.PROTECTIVE_STOP] * 4 and branches[4:] == [Branch.POSITION] * 3


def test_fdcm_latch_survives_protective_stop():
    c = APFController(CFG, KIN)
    n = unit([0, 0, 1])
    assert c.step(state(), X0 + 0.09 * n, Goal(X0), DT).branch is Branch.FDCM
    assert c.step(state(), None, Goal(X0), DT).branch is Branch.PROTECTIVE_STOP
    assert c.step(state(), X0 + 0.13 * n, Goal(X0), DT).branch is Branch.FDCM


@pytest.mark.parametrize("robot,dt", [
    (RobotState.from_joints(KIN, HOME_Q), float("nan")),
    (RobotState.from_joints(KIN, HOME_Q), 0.0),
    (RobotState(np.full(6, np.nan), np.zeros(6), np.eye(4), np.zeros(6)), DT),
    (object(), DT),
])
def test_invalid_robot_state_or_dt(robot, dt):
    out = APFController(CFG, KIN).step(robot, FAR, Goal(X0), dt)
    assert out.branch is Branch.PROTECTIVE_STOP and not np.any(out.qd)


@pytest.mark.parametrize("goal", [np.array([np.nan, 0, 0]), np.zeros(2), Goal(X0, velocity=[0, np.inf, 0]),
                                  Goal(X0, orientation=np.eye(2)), "here"])
def test_invalid_goal_is_protective_stop(goal):
    out = APFController(CFG, KIN).step(state(), FAR, goal, DT)
    assert out.branch is Branch.PROTECTIVE_STOP and "invalid goal" in out.reason and not np.any(out.qd)


# --- purity --------------------------------------------------------------------------------------------


def test_step_is_pure_and_deterministic():
    s0 = ControllerState()
    args = (state([0, 0.1, 0]), X0 + [0, 0.2, 0.05], Goal(X0 + [0, 0.5, 0]), DT)
    o1, s1 = apf_step(CFG, KIN, s0, *args)
    o2, s2 = apf_step(CFG, KIN, s0, *args)
    np.testing.assert_array_equal(o1.qd, o2.qd)
    assert not s0.fdcm and not s0.protective and s0.hold_R is None
    assert s1.steps == 1 and s0.steps == 0
    # two controllers do not share anything
    a, b = APFController(CFG, KIN), APFController(CFG, KIN)
    a.step(state(), X0 + [0, 0, 0.05], Goal(X0), DT)
    assert a.branch is Branch.FDCM and b.branch is Branch.POSITION


def test_config_validation():
    with pytest.raises(ConfigError, match="d_act < d_dct"):
        APFConfig(d_dct=0.1)
    with pytest.raises(ConfigError, match="d_act < d_at"):
        APFConfig(d_at=0.08, d_act=0.1)
    with pytest.raises(ConfigError, match="unknown APFConfig key"):
        APFConfig.from_dict({"d_at": 0.3, "dat": 0.2})
    assert APFConfig.from_dict(CFG.to_dict()) == CFG
    assert (CFG.d_at, CFG.d_act, CFG.d_dct, CFG.theta_obs_deg, CFG.v_max, CFG.rate_hz) == (0.30, 0.10, 0.15, 45.0, 0.2, 100.0)


# --- closed loop in the simulator ---------------------------------------------------------------------------


def run(goal_offset, hands=None, seconds=10.0, cfg=CFG):
    robot = SimRobot()
    c = APFController(cfg, robot.kinematics)
    s = robot.read_state()
    A = s.tcp_position.copy()
    R0 = s.tcp_pose[:3, :3].copy()
    B = A + np.asarray(goal_offset, float)
    log = {"d": [], "branch": [], "x": [], "v": []}
    for k in range(int(round(seconds / DT))):
        s = robot.read_state()
        hand = FAR if hands is None else hands(k * DT, A, B, s.tcp_position)
        out = c.step(s, hand, Goal(B), DT)
        robot.apply(out.qd, DT, free_drive=out.free_drive, stop=out.protective_stop)
        log["d"].append(out.d_ro)
        log["branch"].append(out.branch)
        log["x"].append(robot.read_state().tcp_position)
        log["v"].append(out.v_tcp)
    log = {k: np.array(v) if k != "branch" else v for k, v in log.items()}
    log["A"], log["B"], log["R0"], log["robot"] = A, B, R0, robot
    return log


@pytest.mark.parametrize("offset", [(0.0, 0.6, 0.0), (0.3, 0.4, -0.2), (-0.2, 0.3, 0.25)])
def test_reaches_goal_smoothly_when_no_hand_near(offset):
    log = run(offset, seconds=8.0)
    x, v, B = log["x"], log["v"], log["B"]
    assert np.linalg.norm(x[-1] - B) < 1e-3
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= CFG.v_max + 1e-12
    assert speed.max() > 0.95 * CFG.v_max  # it does cruise at 0.2 m/s
    assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=1)) <= CFG.a_max * DT + 1e-9  # no velocity steps
    assert set(log["branch"]) == {Branch.POSITION}
    R = log["robot"].read_state().tcp_pose[:3, :3]
    assert np.linalg.norm(orientation_error(log["R0"], R)) < 1e-3  # orientation held


def test_straight_axis_move_stays_on_line():
    log = run((0.0, 0.6, 0.0), seconds=5.0)
    lateral = log["x"][:, [0, 2]] - log["A"][[0, 2]]
    assert np.max(np.abs(lateral)) < 5e-4


@pytest.mark.parametrize("hand_offset", [(0, 0, 0), (0, 0, 0.05), (0.05, 0, 0), (-0.03, 0, 0.02), (0, 0.05, -0.04)])
def test_static_hand_on_path_is_passed_around(hand_offset):
    # Experiment 2: a static hand in the middle of the straight A->B path
    # (A and B both farther than d_AT from it).
    def hand(t, A, B, x):
        return (A + B) / 2 + np.asarray(hand_offset, float)

    log = run((0.0, 0.8, 0.0), hands=hand, seconds=12.0)
    d = log["d"]
    entered_fdcm = Branch.FDCM in log["branch"]
    assert entered_fdcm or d.min() > CFG.d_act  # the required property ...
    assert not entered_fdcm and d.min() > CFG.d_act  # ... and, with our defaults, without stopping
    assert d.min() < CFG.d_at  # it did have to avoid
    assert np.linalg.norm(log["x"][-1] - log["B"]) < 1e-3  # and still got there
    assert {Branch.COLLISION_I, Branch.POSITION} <= set(log["branch"])


def test_hand_moving_into_tcp_triggers_fdcm_and_resumes():
    # A hand that comes down onto the TCP faster than it can dodge forces
    # FDCM; when it withdraws past d_DCT the robot resumes and gets there.
    def hand(t, A, B, x):
        if t < 3.0:
            return x + [0.0, 0.0, max(0.4 - 0.5 * t, 0.08)]  # closing in from above, then resting
        return x + [0.0, 0.0, 2.0]  # gone

    log = run((0.0, 0.3, 0.0), hands=hand, seconds=8.0)
    br = log["branch"]
    assert Branch.FDCM in br
    i = br.index(Branch.FDCM)
    assert log["d"][i] <= CFG.d_act
    assert np.linalg.norm(log["x"][-1] - log["B"]) < 1e-3


def test_real_mocap_estimate_is_understood():
    from cohaptics.mocap import HandEstimate

    bad = HandEstimate(False, None, "stale: newest tracker sample is 0.300 s old (limit 0.050 s)", "stale", None)
    out = APFController(CFG, KIN).step(state(), bad, Goal(X0), DT)
    assert out.branch is Branch.PROTECTIVE_STOP and "stale" in out.reason
    good = HandEstimate(True, X0 + np.array([0.0, 0.0, 0.25]), None, None, None)
    out = APFController(CFG, KIN).step(state(), good, Goal(X0), DT)
    assert out.branch is Branch.COLLISION_II and out.d_ro == pytest.approx(0.25)
