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
    on_forearm = a[2] + 0.8 * (b[2] - a[2])  # on the robot's forearm link, towards its wrist
    wrist = on_forearm + [0.0, 0.0, -0.20]
    wb = whole_body_distance(kin, HOME_Q, wrist, wrist + [0.0, 0.25, 0.0])
    assert wb.link == 2 and wb.link in ARM_LINKS and wb.not_tcp
    assert wb.distance == pytest.approx(0.20 - 0.065 - 0.04, abs=1e-6)  # surface to surface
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
