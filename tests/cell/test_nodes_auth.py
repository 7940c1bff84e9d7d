"""Messages that drive haptics or relax the robot are authenticated: a bus
peer without the sender's key can neither hide a robot from a worker's
device nor claim a worker is cued."""

from __future__ import annotations

import pytest

from cohaptics.cell.bus import KIND_HEALTH, KIND_STATE, Sealer, encode_health, encode_state, open_session
from cohaptics.mocap.pose_auth import TrackerKey
from cohaptics.robot import SimRobot

from cell_helpers import Cell, FixedHand, client_bus, pump

TCP = SimRobot().read_state().tcp_position


@pytest.fixture
def forger():
    made, tokens = [], []

    def make(port, key_expr, token=None):
        s = open_session(client_bus(port))
        made.append(s)
        if token is not None:  # anyone may declare a liveliness token: it is never trusted alone
            tokens.append(s.liveliness().declare_token(token))
        return s.declare_publisher(key_expr), Sealer(TrackerKey.generate())
    yield make
    tokens.clear()
    for s in made:
        s.close()


def test_a_forged_robot_state_is_refused_and_the_device_warns(forger):
    c = Cell(workers=("w1",), robots=("r1",), tracker=False).start()
    try:
        c.robots.pop("r1").close()  # only the forger speaks for r1
        pub, sealer = forger(c.port, c.kx.state("r1"))
        far = encode_state({"t": 0.0, "tcp": [0.0] * 3, "links": [[0.0] * 3] * 7, "v_tcp": [0.0] * 3,
                            "branch": "position", "stop": False, "workers": {"w1": {"d": 5.0, "mode": "position"}}})

        class Forge:
            def step(self):
                pub.put(sealer.seal(KIND_STATE, c.kx.state("r1"), far))
        h = c.haptics["w1"]
        pump([Forge(), h], 2.0, until=lambda: bool(h.last and "other_sender" in h.last[0].reason))
        choice, sp = h.last
        assert choice.d is None and choice.mode == "protective_stop" and "state refused" in choice.reason
    finally:
        c.close()


def test_a_forged_cued_report_does_not_lift_the_haptics_lost_policy(forger):
    c = Cell(workers=("w1",), robots=("r1",), hands={"w1": FixedHand(TCP + [0.0, 0.0, 0.5])}, devices=None).start()
    try:
        pub, sealer = forger(c.port, c.kx.health("w1"), token=c.kx.alive("haptics", "w1"))

        class Forge:
            def step(self):
                pub.put(sealer.seal(KIND_HEALTH, c.kx.health("w1"), encode_health([{"worker": "w1", "cued": True, "reason": "cues confirmed"}])))
        r = c.robots["r1"]
        pump([Forge(), *c.nodes], 2.0, until=lambda: bool(r.last and "other_sender" in r.last.haptics_lost.get("w1", "")))
        assert "haptics report refused: other_sender" in r.last.haptics_lost["w1"]
        assert r.stats.haptics_lost_steps > 0
    finally:
        c.close()
