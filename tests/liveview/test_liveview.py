"""The live view, end to end: a real run_live loop (simulated robot and hand,
the emulated RecyGlide) publishes through foxglove-sdk's WebSocket server;
a Foxglove WebSocket protocol (v1) client (the `websockets` package) subscribes to the
advertised channels, decodes them per their advertised encoding and checks
them against the cycles the loop reported."""

import asyncio
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="needs the live extra")
websockets = pytest.importorskip("websockets")

from cohaptics.control import APFConfig  # noqa: E402
from cohaptics.device import connect  # noqa: E402
from cohaptics.live import ControllerClock, GoalCycler, LiveHooks, LiveSpec, default_goals, open_tracker, run_live  # noqa: E402
from cohaptics.liveview import open_live_view, topics  # noqa: E402
from cohaptics.liveview.layout import layout_json, layout_path  # noqa: E402
from cohaptics.liveview.scene import ENTITY_ROBOT, ENTITY_TCP, point_entity_id  # noqa: E402
from cohaptics.robot.capsules import robot_segments  # noqa: E402
from cohaptics.robot.sim import SimRobot  # noqa: E402
from cohaptics.telemetry import Telemetry  # noqa: E402

from .foxglove_ws import SUBPROTOCOL, Client  # noqa: E402

ALL = (topics.SCENE, topics.CONTROL, topics.DEVICE, topics.EVENTS)
REPO = Path(__file__).resolve().parents[2]


class _Keep:
    """Keeps a copy of what the loop reported, to compare with what arrived."""

    def __init__(self):
        self.cycles = []

    def cycle(self, c):
        self.cycles.append((c.t, c.q.copy(), c.tcp.copy(), np.array(c.points), c.branch, np.array(c.d_ro),
                            c.haptics_ok, c.setpoint))

    def event(self, e):
        pass

    def close(self):
        pass


async def _wait(predicate, what, timeout=10.0):
    """Wait for a condition the server reaches on its own threads (a bound, not a timing check)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not predicate():
        assert loop.time() < end, "timed out waiting for " + what
        await asyncio.sleep(0.01)


async def _session(view, run):
    async with websockets.connect(view.url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        client = Client(ws)
        await asyncio.wait_for(client.read_advertisements(ALL), 10)
        await client.subscribe(ALL)
        await _wait(lambda: view.channels.control.has_sinks() and view.channels.scene.has_sinks(), "the subscriptions")
        keep = await run()
        while len(client.messages.get(topics.CONTROL, ())) < len(keep.cycles):
            client.take(await asyncio.wait_for(ws.recv(), 10))
        return client, keep


def _assert_loopback_only(port):
    """The server listens on 127.0.0.1 only: this host's other address is refused."""
    import socket

    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.connect(("10.255.255.255", 9))  # picks the outgoing interface; a UDP connect sends nothing
            other = u.getsockname()[0]
    except OSError:
        return  # no route off this host: nothing else to reach the server by
    if other.startswith("127.") or other == "0.0.0.0":
        return
    with socket.socket() as s, pytest.raises(OSError):
        s.settimeout(2.0)
        s.connect((other, port))


def _loop_run(view):
    async def run():
        robot = SimRobot()
        points = default_goals(robot)
        clock = ControllerClock()
        tracker = open_tracker("sim", sim_center=points[0], clock=clock)
        device = await connect("emu:")
        keep = _Keep()
        tel = Telemetry([keep, view])
        try:
            await run_live(robot, tracker, device, goals=GoalCycler(points), clock=clock.tick, spec=LiveSpec(duration=0.6),
                           hooks=LiveHooks(telemetry=tel))
        finally:
            await device.close()
            tracker.close()
        return keep
    return run


def test_live_view_serves_the_loop_state_over_the_foxglove_protocol():
    cfg = APFConfig()
    robot = SimRobot()
    view = open_live_view(robot.kinematics, d_at=cfg.d_at, d_act=cfg.d_act, port=0)
    try:
        _assert_loopback_only(view.port)
        client, keep = asyncio.run(_session(view, _loop_run(view)))
    finally:
        view.close()
    ch = client.channels
    assert ch[topics.SCENE]["encoding"] == "protobuf" and ch[topics.SCENE]["schemaName"] == "foxglove.SceneUpdate"
    assert ch[topics.CONTROL]["encoding"] == "json"
    assert json.loads(ch[topics.CONTROL]["schema"]) == topics.CONTROL_SCHEMA
    _check_control(client.messages[topics.CONTROL], keep.cycles)
    _check_device(client.messages[topics.DEVICE], keep.cycles)
    _check_scene(client.messages[topics.SCENE], keep.cycles, robot.kinematics, cfg)


def _check_control(msgs, cycles):
    assert len(msgs) == len(cycles) > 10
    for (_, m), (t, q, tcp, pts, branch, d_ro, _, _) in zip(msgs, cycles):
        assert m["t"] == t and m["branch"] == branch
        finite = d_ro[np.isfinite(d_ro)]
        assert (m["d_ro"] is None) == (finite.size == 0)
        if finite.size:
            assert m["d_ro"] == pytest.approx(float(finite.min()))
    speeds = [m["speed"] for _, m in msgs[1:]]
    assert all(s is not None and s >= 0 for s in speeds) and max(speeds) > 0.0  # the arm moves
    assert any(m["d_ro"] is not None for _, m in msgs)  # the simulated hand is seen


def _check_device(msgs, cycles):
    assert len(msgs) >= len(cycles) - 1
    last = msgs[-1][1]
    sp = cycles[len(msgs) - 1][7]
    assert last["link"] == "up" and last["setpoint"]["position_mm"] == pytest.approx(sp.position_mm)
    assert any(m["haptics_ok"] for _, m in msgs)  # the emulated device confirms its cues
    st = [m["status"] for _, m in msgs if m["status"] is not None]
    assert st and set(st[-1]) == {"state", "position_mm", "depth_mm", "m1", "m2", "slot"}


def _check_scene(msgs, cycles, kin, cfg):
    assert 3 <= len(msgs) <= len(cycles)  # thinned to scene_hz
    by_t = {round(c[0], 9): c for c in cycles}
    _, scene = msgs[-1]
    ents = {e["id"]: e for e in scene["entities"]}
    # which cycle is it? the TCP sphere sits at that cycle's TCP
    tcp_pos = ents[ENTITY_TCP]["spheres"][0]["pose"]["position"]
    match = [c for c in by_t.values() if np.allclose(c[2], [tcp_pos.get(k, 0.0) for k in "xyz"], atol=1e-9)]
    assert match, "the scene's TCP is no cycle's TCP"
    t, q, tcp, pts, *_ = match[-1]
    starts, ends, radii = robot_segments(kin, q)
    lines = ents[ENTITY_ROBOT]["lines"]
    assert len(lines) == len(radii)
    for line, a, b, r in zip(lines, starts, ends, radii):
        got = np.array([[p.get(k, 0.0) for k in "xyz"] for p in line["points"]])
        assert np.allclose(got, [a, b], atol=1e-9) and line["thickness"] == pytest.approx(2 * r)
    for i, p in enumerate(pts):
        if np.all(np.isfinite(p)):
            sph = ents[point_entity_id(i)]["spheres"]
            sizes = sorted(s["size"]["x"] for s in sph)
            assert sizes[1:] == pytest.approx(sorted([2 * cfg.d_act, 2 * cfg.d_at]))
            centre = sph[0]["pose"]["position"]
            assert np.allclose([centre.get(k, 0.0) for k in "xyz"], p, atol=1e-9)


def test_live_view_refuses_a_missing_extra_in_one_line(monkeypatch):
    import importlib.util

    from cohaptics.extras import MissingExtraError

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "foxglove" else real(name, *a))
    with pytest.raises(MissingExtraError) as err:
        open_live_view(SimRobot().kinematics, d_at=0.3, d_act=0.1, port=0)
    msg = str(err.value)
    assert "\n" not in msg and "cohaptics[live]" in msg


def test_shipped_layout_is_the_generated_one_and_names_our_topics():
    shipped = (REPO / "host" / "cohaptics" / "data" / "foxglove" / "cohaptics-layout.json").read_text()
    assert shipped == layout_json(), ("regenerate: python -m cohaptics.liveview.layout > "
                                      "host/cohaptics/data/foxglove/cohaptics-layout.json")
    assert Path(layout_path()).read_text() == shipped  # found as package data
    for topic in ALL:
        assert topic in shipped
    assert not math.isnan(APFConfig().d_at)
