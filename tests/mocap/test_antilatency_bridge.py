"""tools/antilatency_bridge.py, the sending half: a stand-in for the SDK
reader (its text lines; the Antilatency SDK and hardware are not here)
feeds the real bridge, whose signed CHP3 datagrams go into the real
UdpPoseSource and SampleGuard over loopback, and whose PoseSender answers
the source's challenges. The freshness bounds are loosened to seconds here:
what these tests check is the content, on a shared machine (the age bound
has its own tests, test_pose_age.py)."""

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest

from cohaptics.freshness import FreshnessPolicy
from cohaptics.mocap import HandTracker, TrackerKey, UdpPoseSource
from cohaptics.mocap.pose_auth import PoseSender

TOOL = Path(__file__).resolve().parents[2] / "tools" / "antilatency_bridge.py"
spec = importlib.util.spec_from_file_location("antilatency_bridge", TOOL)
bridge_mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bridge_mod)


@pytest.fixture
def link():
    key = TrackerKey.generate("alt")
    source = UdpPoseSource(0, "127.0.0.1", key=key, freshness=FreshnessPolicy(max_age=10.0, max_rtt=5.0))
    bridge = bridge_mod.Bridge(PoseSender(key, [source.address]))
    yield bridge, source
    bridge.close()
    source.close()


def _receive(source, n_before):
    end = time.monotonic() + 10.0
    while source.stats.received <= n_before and time.monotonic() < end:
        source.read()
        time.sleep(0.005)
    return source.read()


def _echoed(bridge, source, line):
    """The first state makes the source challenge the bridge; the second echoes it."""
    bridge.send_line(line)
    _receive(source, 0)
    bridge.send_line(line)
    return _receive(source, 1)


def test_an_optical_fix_arrives_signed_and_right_handed(link):
    bridge, source = link
    sample = _echoed(bridge, source, "Tracking6Dof 0.1 1.2 0.7 1 0 0 0")  # Unity frame: y up, z forward
    assert source.stats.echoes == 1 and source.stats.accepted == 1 and source.take_fault() is None
    np.testing.assert_allclose(sample.position, [0.1, 0.7, 1.2], atol=1e-6)  # z up


def test_the_frame_conversion_is_the_reflection_of_the_rotation():
    """R' = M R M for the y<->z swap M, checked on a rotation about x."""
    a = 0.4
    quat = (np.cos(a / 2), np.sin(a / 2), 0.0, 0.0)
    _, q2 = bridge_mod.to_right_handed((0, 0, 0), quat)

    def mat(q):
        w, x, y, z = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    M = np.array([[1, 0, 0], [0, 0, 1], [0, 1, 0]])
    np.testing.assert_allclose(mat(q2), M @ mat(quat) @ M, atol=1e-12)


@pytest.mark.parametrize("line", [
    "TrackingBlind6Dof 0.1 1.2 0.7 1 0 0 0",  # optical tracking lost, IMU extrapolating
    "InertialDataInitialization 0 0 0 1 0 0 0",
    "Tracking6Dof 0.1 nan 0.7 1 0 0 0",
    "Tracking6Dof 0.1 1.2",  # unreadable
])
def test_anything_but_an_optical_fix_stops_the_robot(link, line):
    bridge, source = link
    tracker = HandTracker(source)
    for i in range(5):
        bridge.send_line("Tracking6Dof 0.1 1.2 %.3f 1 0 0 0" % (0.7 + 0.001 * i))
        _receive(source, i)
        est = tracker.update(time.monotonic())
    assert est.ok
    bridge.send_line(line)
    _receive(source, 5)
    est = tracker.update(time.monotonic())
    assert not est.ok and est.code == "nonfinite" and est.position is None
    assert bridge.lost == 1
