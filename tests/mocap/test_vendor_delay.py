"""Vendor streams carry no MAC, but NatNet and QTM stamp their frames: a
relay that starts holding every frame mid-session (issue 22 §2) shows as
age, and the guard stops the robot for as long as it holds them. Run on
each vendor's own client library against its loopback server (rigs.py);
the server's ``hold`` is the relay. libmotioncapture's bindings give no
timestamp, so it cannot see this (docs/mocap.md): not run for it."""

import time

import pytest

from mocap_helpers import code, ok, until
from rigs import NatNetRig, QtmRig, both, rig, tracker  # noqa: F401 (fixtures)

pytestmark = pytest.mark.parametrize("both", [NatNetRig, QtmRig], ids=["natnet", "qtm"], indirect=True)


def test_a_relay_holding_every_frame_mid_session_is_stale_while_it_holds(rig, tracker):
    until(tracker, ok, "a valid estimate")
    rig.hold(0.3)  # longer than the sources' 0.25 s silence: they reconnect, and the delay stays seen
    until(tracker, code("stale"), "the hold")
    time.sleep(0.6)  # the held frames flow again, each 0.3 s late
    seen = []
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        est = tracker.update(time.monotonic())
        seen.append(est.code)
        time.sleep(0.01)
    # Never ok while held; the hold may also have forced a reconnect on the way.
    assert None not in seen and "stale" in seen, set(seen)
    rig.hold(0.0)  # the relay lets go: back to normal
    until(tracker, ok, "recovery")


def test_the_stamp_is_the_trackers_not_the_arrival(rig, tracker):
    est, _ = until(tracker, ok, "a valid estimate")
    assert est.sample.source_t is not None  # the tracker's own timestamp
    assert tracker.source.delay.floor is not None
