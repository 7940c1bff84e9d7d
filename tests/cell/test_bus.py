"""The bus layout and its encodings (cohaptics.cell.bus, docs/bus.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cohaptics.cell import bus as B
from cohaptics.cell.config import CellKeys, Roster
from cohaptics.extras import MissingExtraError
from cohaptics.mocap.pose_auth import TrackerKey


def test_key_expressions_are_versioned_and_named():
    k = B.Keys("cellA")
    assert k.points("tracker") == "cohaptics/v2/cellA/tracker/tracker/points"
    assert k.state("r2") == "cohaptics/v2/cellA/robot/r2/state"
    assert k.health("h1") == "cohaptics/v2/cellA/haptics/h1/health"
    assert k.challenge("robot", "r2", "tracker", "t1") == "cohaptics/v2/cellA/echo/robot/r2/tracker/t1"
    assert k.device("w1") == "cohaptics/v2/cellA/device/w1/cmd"
    assert k.alive("haptics", "w1") == "cohaptics/v2/cellA/alive/haptics/w1"
    assert k.name_of(k.points("t7")) == "t7" and k.name_of(k.alive("robot", "r3")) == "r3"
    assert k.name_of(k.challenge("haptics", "w4", "robot", "r1")) == "w4" and k.name_of(k.health("h5")) == "h5"


@pytest.mark.parametrize("name", ["", "a/b", "w*", "x" * 65, "$w"])
def test_names_that_would_break_a_key_expression_are_refused(name):
    with pytest.raises(B.BusError, match="letters, digits"):
        B.Keys().points(name)


def test_bus_config_keeps_tests_on_loopback():
    with pytest.raises(B.BusError, match="not loopback"):
        B.BusConfig(connect=("tcp/10.0.0.5:7447",))
    assert B.BusConfig(connect=("tcp/10.0.0.5:7447",), allow_remote=True).connect
    with pytest.raises(B.BusError, match="tcp/HOST:PORT"):
        B.BusConfig(listen=("udp/127.0.0.1:1",))
    with pytest.raises(B.BusError, match="scouting is off"):
        B.BusConfig()
    with pytest.raises(B.BusError, match="bus mode"):
        B.BusConfig(listen=("tcp/127.0.0.1:1",), mode="mesh")


def test_session_config_turns_scouting_off():
    cfg = B.session_config(B.BusConfig(listen=("tcp/127.0.0.1:7999",), mode="router"))
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    assert "tcp/127.0.0.1:7999" in cfg.get_json("listen/endpoints")
    assert cfg.get_json("mode") == '"router"'


def test_missing_zenoh_names_the_cell_extra(monkeypatch):
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: None)
    with pytest.raises(MissingExtraError, match=r"cohaptics\[cell\]"):
        B.session_config(B.BusConfig(listen=("tcp/127.0.0.1:7999",)))


KX = B.Keys("cellA").state("r1")


def test_points_carry_every_worker_of_a_tracker_in_one_message():
    body = B.encode_points(12.5, {"w1": [[0.1, 0.2, 0.3], [math.nan] * 3], "w2": [[1, 2, 3], [4, 5, 6]]}, 2)
    t, pts = B.decode_points(body, 2)
    assert t == 12.5 and list(pts) == ["w1", "w2"]
    assert np.allclose(pts["w1"][0], [0.1, 0.2, 0.3]) and np.isnan(pts["w1"][1]).all()
    assert np.array_equal(pts["w2"], [[1, 2, 3], [4, 5, 6]])
    with pytest.raises(B.BusError, match="expected 1"):
        B.decode_points(body, 1)
    with pytest.raises(B.BusError, match="cut short"):
        B.decode_points(body[:-1], 2)
    with pytest.raises(B.BusError, match="left over"):
        B.decode_points(body + b"x", 2)


def test_state_is_struct_packed_and_round_trips():
    body = {"v": 2, "robot": "r1", "t": 3.25, "tcp": [0.1, 0.2, 0.3], "links": [[i, i + 0.5, -i] for i in range(7)],
            "branch": "collision_I", "stop": False, "v_tcp": [0.01, 0.0, -0.02], "nearest": "w2",
            "reason": "d_RO=0.2", "haptics_lost": ["w1"],
            "workers": {"w1": {"d": None, "mode": "protective_stop"}, "w2": {"d": 0.25, "mode": "collision_I"}}}
    raw = B.encode_state(body)
    assert b"workers" not in raw and len(raw) == 224 + 4 + 2 + 8 + 2 * (3 + 10)  # binary, not JSON
    assert B.decode_state(raw, "r1") == body
    with pytest.raises(B.BusError, match="branch code"):
        B.decode_state(raw[:224] + bytes([9]) + raw[225:], "r1")


def test_health_carries_every_worker_of_a_host_in_one_message():
    raw = B.encode_health([{"worker": "w1", "cued": True, "reason": "cues confirmed", "robot": "r3", "d": 0.42},
                           {"worker": "w2", "cued": False, "reason": "", "robot": None, "d": None}])
    got = B.decode_health(raw)
    assert got["w1"] == {"v": 2, "worker": "w1", "cued": True, "reason": "cues confirmed", "robot": "r3", "d": 0.42}
    assert got["w2"]["robot"] is None and got["w2"]["d"] is None and got["w2"]["cued"] is False
    with pytest.raises(B.BusError, match="cut short"):
        B.decode_health(raw[:-3])


def test_a_frame_is_bound_to_its_key_its_kind_its_cell_and_its_stream():
    key = TrackerKey.generate()
    s = B.Sealer(key)
    msg = s.seal(B.KIND_STATE, KX, b"body", [b"n" * 8, b"m" * 8])
    f = B.open_frame(msg, key, B.KIND_STATE, KX)
    assert f.body == b"body" and f.counter == s.counter and f.echoes == (b"n" * 8, b"m" * 8)
    with pytest.raises(B.BusError, match="kind 3"):
        B.open_frame(msg, key, B.KIND_HEALTH, KX)
    for other in (B.Keys("cellB").state("r1"), B.Keys("cellA").state("r2")):  # another cell, another stream
        with pytest.raises(B.BusError) as e:
            B.open_frame(msg, key, B.KIND_STATE, other)
        assert e.value.code == "bad_mac"
    bad = bytearray(msg)
    bad[-20] ^= 1
    with pytest.raises(B.BusError) as e:
        B.open_frame(bytes(bad), key, B.KIND_STATE, KX)
    assert e.value.code == "bad_mac"
    with pytest.raises(B.BusError) as e:
        B.open_frame(msg, TrackerKey.generate(), B.KIND_STATE, KX)
    assert e.value.code == "other_sender"


def test_a_v1_message_is_refused_with_one_line():
    for v1 in (b"CHB1" + bytes(40), b"CHP2" + bytes(65)):
        with pytest.raises(B.BusError, match="layout v1 message .* refused.*update the sending node") as e:
            B.open_frame(v1, TrackerKey.generate(), B.KIND_STATE, KX)
        assert "\n" not in str(e.value)


def test_a_json_body_cannot_carry_nan():
    with pytest.raises(B.BusError, match="finite"):
        B.seal_json(B.Sealer(TrackerKey.generate()), B.KIND_COMMAND, KX, {"d": math.nan})


def test_challenges_are_tiny_and_only_challenges_decode():
    msg = B.encode_challenge(77, b"12345678")
    assert len(msg) == 21 and B.decode_challenge(msg) == (77, b"12345678")
    assert B.decode_challenge(msg[:-1]) is None and B.decode_challenge(b"CHB1" + msg[4:]) is None


def test_counter_check_refuses_replays_and_old_recordings():
    wall = [1000.0]
    cc = B.CounterCheck(max_skew=2.0, wall=lambda: wall[0])
    cc.check(int(999.99 * 1e6))
    with pytest.raises(B.BusError) as e:
        cc.check(int(999.99 * 1e6))
    assert e.value.code == "replay"
    with pytest.raises(B.BusError, match="off this host's clock"):
        cc.check(int(990.0 * 1e6))


def test_inbox_keeps_the_newest_and_counts():
    box = B.Inbox(clock=iter(range(100)).__next__)
    for i in range(5):
        box.put("w1", b"%d" % i)
    assert box.take("w1") == (b"4", 5, 4)  # arrival time of the newest
    assert box.take("w1") == (None, 0, 0.0) and box.take("nobody") == (None, 0, 0.0)


def test_a_rostered_inbox_ignores_other_names():
    box = B.Inbox(["w1"])
    for i in range(1000):
        box.put("intruder%d" % i, b"x")
    box.put("w1", b"p")
    assert box.take("w1")[:2] == (b"p", 1) and box.take("intruder3")[:2] == (None, 0)
    assert len(box._slots) == 1


def test_node_keys_come_from_the_key_store():
    with pytest.raises(B.BusError, match="keys tracker new robot.r1"):
        B.node_key("robot", "r1")
    k = B.node_key("robot", "r1", create=True)
    assert B.node_key("robot", "r1") == k and k.name == "robot.r1"
    keys = CellKeys.from_store(Roster(("w1",), ("r1",)), create=True)
    assert keys.robot["r1"] == k and keys.tracker["tracker"].name == "tracker.tracker" != keys.haptics["w1"].name


def test_roster_refuses_duplicates():
    with pytest.raises(B.BusError, match="twice"):
        Roster(("w1", "w1"))


def test_roster_trackers_publish_every_worker_once():
    r = Roster(("w1", "w2", "w3"), ("r1",), trackers={"ta": ["w1", "w3"], "tb": ["w2"]})
    assert r.tracker_names == ("ta", "tb") and r.workers_of("ta") == ("w1", "w3")
    assert Roster(("w1",)).trackers == (("tracker", ("w1",)),)
    with pytest.raises(B.BusError, match="exactly once"):
        Roster(("w1", "w2"), trackers={"ta": ["w1"]})
    with pytest.raises(B.BusError, match="exactly once"):
        Roster(("w1",), trackers={"ta": ["w1"], "tb": ["w1"]})
    hosted = Roster(("w1", "w2"), ("r1",), hosts={"h1": ["w1", "w2"]})
    assert hosted.host_of("w2") == "h1" and Roster(("w1",)).host_names == ("w1",)
    with pytest.raises(B.BusError, match="exactly once"):
        Roster(("w1", "w2"), hosts={"h1": ["w1"]})
