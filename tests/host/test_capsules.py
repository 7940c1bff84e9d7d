"""Whole-body distance: segment distances against hand-computed cases, the
vectorised form against a per-pair loop, the elbow model, and a forearm
that the robot's forearm link reaches before the TCP."""

import numpy as np
import pytest

from cohaptics.robot import HOME_Q, SimRobot
from cohaptics.robot.capsules import (
    ARM_LINKS,
    UR10_CAPSULES,
    elbow_point,
    robot_segments,
    segment_distances,
    whole_body_distance,
)


def _seg(p0, p1, q0, q1):
    d, s = segment_distances(*(np.array([x], float) for x in (p0, p1, q0, q1)))
    return float(d[0]), float(s[0])


def test_segment_distances_hand_computed():
    assert _seg((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)) == pytest.approx((1.0, 0.0))  # parallel, 1 apart
    d, s = _seg((0, 0, 0), (2, 0, 0), (1, -1, 1), (1, 1, 1))  # crossing above, 1 apart, at the middle
    assert (d, s) == pytest.approx((1.0, 0.5))
    assert _seg((0, 0, 0), (1, 0, 0), (3, 4, 0), (3, 4, 0))[0] == pytest.approx(np.hypot(2, 4))  # point past the end
    assert _seg((0, 0, 0), (0, 0, 0), (0, 0, 5), (0, 0, 5))[0] == pytest.approx(5.0)  # two points
    assert _seg((0, 0, 0), (1, 1, 0), (0, 1, 0), (1, 0, 0))[0] == pytest.approx(0.0)  # intersecting


def test_vectorised_equals_one_by_one():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(200, 4, 3))
    d, s = segment_distances(P[:, 0], P[:, 1], P[:, 2], P[:, 3])
    for i in range(0, 200, 17):
        di, si = _seg(*P[i])
        assert d[i] == pytest.approx(di) and s[i] == pytest.approx(si)
        # brute force over a fine grid of both segments bounds it from above
        t = np.linspace(0, 1, 201)[:, None]
        a = P[i, 0] + t * (P[i, 1] - P[i, 0])
        b = P[i, 2] + t * (P[i, 3] - P[i, 2])
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))
        assert di <= brute + 1e-12 and brute - di < 0.02


def test_elbow_has_the_arm_lengths_and_hangs_down():
    s, w = np.array([-1.35, -0.15, 0.45]), np.array([-0.95, -0.05, 0.15])
    e = elbow_point(s, w)
    assert np.linalg.norm(e - s) == pytest.approx(0.30) and np.linalg.norm(e - w) == pytest.approx(0.27)
    assert e[2] < (s[2] + w[2]) / 2  # below the shoulder-wrist line
    far = elbow_point(s, s + [1.0, 0, 0])
    assert far == pytest.approx(s + [0.30 / 0.57, 0, 0])  # out of reach: straight arm


def test_robot_forearm_link_can_be_closer_than_the_tcp():
    kin = SimRobot().kinematics
    a, b, r = robot_segments(kin, HOME_Q)
    assert a.shape == (len(UR10_CAPSULES), 3) and np.allclose(b[-1], kin.fk(HOME_Q)[:3, 3])
    on_forearm = a[4] + 0.8 * (b[4] - a[4])  # on the robot's forearm link, towards its wrist
    wrist = on_forearm + [0.0, 0.0, -0.20]
    wb = whole_body_distance(kin, HOME_Q, wrist, wrist + [0.0, 0.25, 0.0])
    assert wb.link == 4 and wb.link in ARM_LINKS and wb.not_tcp
    assert wb.distance == pytest.approx(0.20 - 0.05 - 0.04, abs=1e-6)  # surface to surface
    assert wb.tcp_distance > wb.distance + 0.1
    near_tcp = whole_body_distance(kin, HOME_Q, b[-1] + [0.0, 0.0, -0.3], b[-1] + [-0.25, 0.0, -0.3])
    assert not near_tcp.not_tcp


def test_whole_body_option_feeds_the_renderer_the_smaller_distance():
    from cohaptics.sim.runner import run_exp3
    from cohaptics.sim.scenarios import Exp3Scenario

    tcp_only = run_exp3("with", 0, Exp3Scenario(objects=1))
    wb = run_exp3("with", 0, Exp3Scenario(objects=1, whole_body=True))
    stats = wb.info["whole_body"]
    assert stats["samples"] > 0 and 0.0 <= stats["not_tcp_share"] <= 1.0
    n = min(tcp_only.n, wb.n, 300)  # before the runs diverge, the hand is the same
    assert np.all(wb.d[:n] <= tcp_only.d[:n] + 1e-12)
    assert np.any(wb.d[:n] < tcp_only.d[:n] - 0.01)  # surface distances are smaller than TCP-to-wrist


# --- the capsules against an independent construction: ur_description's URDF (issue 23 §4) ---------
# tests/data/ur10_robot.urdf is ur_description's UR10 (ROS-Industrial, BSD) as the example-robot-data
# 6.0.0 wheel on PyPI ships it (cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/),
# copied unchanged: the joint chain below is built from its <joint> origins, not from our DH table.

URDF = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "ur10_robot.urdf"


def _rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_angle(axis, a):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def _urdf_frames(q):
    """Joint frames (name -> 4x4 in UR's 'base' frame) of the URDF chain base_link -> tool0 at q."""
    import xml.etree.ElementTree as ET

    joints = {j.find("child").get("link"): j for j in ET.parse(URDF).getroot().iter("joint")
              if j.find("child") is not None}  # (the <transmission> elements name joints too)
    chain = []
    link = "tool0"
    while link in joints and link != "base_link":
        j = joints[link]
        chain.append(j)
        link = j.find("parent").get("link")
    chain.reverse()
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    T = np.eye(4)
    T[:3, :3] = _rpy(0, 0, np.pi).T  # UR's 'base' frame is base_link turned by pi about z
    out = {}
    for j in chain:
        o = j.find("origin")
        A = np.eye(4)
        A[:3, :3] = _rpy(*map(float, o.get("rpy").split()))
        A[:3, 3] = list(map(float, o.get("xyz").split()))
        T = T @ A
        out[j.get("name")] = T.copy()
        if j.get("type") == "revolute":
            R = np.eye(4)
            R[:3, :3] = _axis_angle(list(map(float, j.find("axis").get("xyz").split())), q[names.index(j.get("name"))])
            T = T @ R
    out["tool0"] = T
    return out


def _random_q(n=25):
    return np.random.default_rng(7).uniform(-np.pi, np.pi, size=(n, 6))


def test_capsules_lie_on_the_urdf_link_axes():
    from cohaptics.robot.capsules import capsule_points

    kin = SimRobot().kinematics
    for q in _random_q():
        F = _urdf_frames(q)
        assert np.allclose(F["tool0"][:3, 3], kin.fk(q)[:3, 3], atol=1e-6)  # the same arm, the same q
        a, b, _ = robot_segments(kin, q)
        upper_arm_end = F["elbow_joint"] @ np.array([0.0, 0.1719, 0.0, 1.0])  # the upper-arm side of the elbow
        pairs = [(a[2], F["shoulder_lift_joint"][:3, 3]), (b[2], upper_arm_end[:3]),
                 (a[4], F["elbow_joint"][:3, 3]), (b[4], F["wrist_1_joint"][:3, 3]),
                 (b[5], F["wrist_2_joint"][:3, 3]), (b[6], F["wrist_3_joint"][:3, 3]), (b[7], F["tool0"][:3, 3])]
        for ours, urdf in pairs:
            assert np.allclose(ours, urdf, atol=1e-5)
        assert np.allclose(capsule_points(kin, q, [(7, 0.0)])[0], kin.fk(q)[:3, 3])


def test_a_point_on_the_physical_upper_arm_is_reported_on_its_surface():
    # The audit's figure: on the DH skeleton a point on the real upper-arm surface was reported 0.221 m away
    # (median). On the URDF's upper-arm axis, 1 cm outside the tube, the whole-body distance is 1 cm.
    kin = SimRobot().kinematics
    errs = []
    for q in _random_q():
        F = _urdf_frames(q)
        p0, p1 = F["shoulder_lift_joint"][:3, 3], (F["elbow_joint"] @ [0.0, 0.1719, 0.0, 1.0])[:3]
        mid = p0 + 0.5 * (p1 - p0)
        side = np.cross(p1 - p0, F["shoulder_lift_joint"][:3, 1])  # perpendicular to the tube and the lift axis
        side /= np.linalg.norm(side)
        r = UR10_CAPSULES[2][2]
        wrist = mid + side * (r + 0.04 + 0.01)
        wb = whole_body_distance(kin, q, wrist, wrist + side * 0.27)
        errs.append(abs(wb.distance - 0.01))
    assert np.median(errs) < 0.002
