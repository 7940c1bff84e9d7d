"""The simulated cell's tracker node stamps each worker's UDP sample with the
step's time, so a step that runs long (a loaded machine) does not make the
last workers' samples "from the future" and refuse them."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

pytest.importorskip("zenoh")

from cohaptics.cell.bus import BusConfig, Keys  # noqa: E402
from cohaptics.cell.config import CellKeys  # noqa: E402
from cohaptics.cell.simnodes import free_udp_ports, roster_of, tracker_node  # noqa: E402
from cohaptics.cell.world import make_layout  # noqa: E402
from cohaptics.mocap.pose_auth import PoseSigner, TrackerKey  # noqa: E402


def test_a_slow_step_does_not_make_samples_future():
    lay = make_layout(1, 2)
    names = [w.name for w in lay.workers]
    ports = dict(zip(names, free_udp_ports(len(names))))
    bridge = {w: TrackerKey.generate("bridge." + w) for w in names}
    node = tracker_node(lay, BusConfig(connect=("tcp/127.0.0.1:9",)), Keys("cell"), CellKeys.generate(roster_of(lay)),
                        ports, bridge)  # not started: points() needs no bus
    signers = {w: PoseSigner(bridge[w]) for w in names}
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        got = []
        for k in range(6):
            for j, w in enumerate(names):
                sock.sendto(signers[w].packet(time.monotonic(), (0.1 * j, 0.2, 0.3 + 0.001 * k)),
                            ("127.0.0.1", ports[w]))
            time.sleep(0.005)  # the datagrams are in the sockets
            now = node.clock()  # the step reads its time once...
            time.sleep(0.02)  # ...then runs long before it reads the sources
            got.append({w: node.points(w, now) for w in names})
            time.sleep(0.005)
        last = got[-1]
        assert all(np.all(np.isfinite(p)) for p in last.values()), node.unknown
        assert np.allclose(last["w1"][0], (0.1, 0.2, 0.305), atol=0.01)
    finally:
        sock.close()
        for ts in node.trackers.values():
            for t in ts:
                t.close()


def test_a_spec_built_tracker_stamps_udp_samples_at_the_step():
    """The ``--hand w=udp:PORT`` path (spec.build): same rule as the simulated
    cell, the sources read the node's clock, not their own. This path takes
    CHP3 from a real bridge (PoseSender): short steps first, so the echoes
    bound the age, then the slow step."""
    from cohaptics.cell.spec import build
    from cohaptics.device.keystore import KeyStore
    from cohaptics.mocap.pose_auth import PoseSender

    names = ["w1", "w2"]
    ports = dict(zip(names, free_udp_ports(len(names))))
    keys = {w: TrackerKey(*KeyStore().new_tracker("bridge." + w)) for w in names}
    node = build({"kind": "tracker", "bus": {"connect": ["tcp/127.0.0.1:9"]}, "create_keys": True,
                  "roster": {"workers": names, "robots": ["r1"]},
                  "hands": {w: {"source": "udp:%d" % ports[w], "tracker_key": "bridge." + w} for w in names}})
    bridges = {w: PoseSender(keys[w], [("127.0.0.1", ports[w])]) for w in names}

    def send(k):
        for w in names:
            bridges[w].send(time.monotonic(), (0.1, 0.2, 0.3 + 0.001 * k))

    try:
        for k in range(40):  # quick steps: the first echoes, then the guard's 3 fresh samples
            send(k)
            time.sleep(0.002)
            got = {w: node.points(w, node.clock()) for w in names}
            if all(np.all(np.isfinite(p)) for p in got.values()):
                break
        send(k + 1)
        time.sleep(0.005)  # the datagrams are in the sockets
        now = node.clock()  # the step reads its time once...
        time.sleep(0.02)  # ...then runs long before it reads the sources
        got = {w: node.points(w, now) for w in names}
        assert all(np.all(np.isfinite(p)) for p in got.values()), node.unknown
    finally:
        for b in bridges.values():
            b.close()
        for ts in node.trackers.values():
            for t in ts:
                t.close()
