"""The live view with Foxglove's own WebSocket client (@foxglove/ws-protocol's
FoxgloveClient, run with node; tests/js): offering the subprotocol
foxglove-sdk's server speaks (foxglove.sdk.v1) it subscribes to every
channel of a real run (run_live: simulated robot and hand, the emulated
device) and decodes every message with its advertised schema. Offering the
client's default (foxglove.websocket.v1) is refused, as the README says."""

import asyncio
import subprocess
import time

from cohaptics.control import APFConfig
from cohaptics.liveview import open_live_view, topics
from cohaptics.liveview.server import SUBPROTOCOL
from cohaptics.robot import SimRobot
from js.run import node_command, node_json

from .test_liveview import _loop_run

CHANNELS = {topics.SCENE: "foxglove.SceneUpdate", topics.TRANSFORMS: "foxglove.FrameTransforms",
            topics.CONTROL: "cohaptics.Control", topics.DEVICE: "cohaptics.Device", topics.EVENTS: "cohaptics.Event"}


def _view():
    cfg = APFConfig()
    return open_live_view(SimRobot().kinematics, d_at=cfg.d_at, d_act=cfg.d_act, port=0)


def test_foxglove_ws_protocol_client_decodes_every_channel_of_a_real_run():
    view = _view()
    try:
        # every channel has messages once the run's events and 20 cycles arrived; 120 s is a failure bound
        proc = subprocess.Popen(node_command("ws_client.mjs", view.url, SUBPROTOCOL, 1, 120), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        chans = view.channels
        while not all(c.has_sinks() for c in (chans.scene, chans.tf, chans.control, chans.device, chans.events)):
            assert proc.poll() is None and time.monotonic() < deadline, "the client never subscribed: %s" % (
                proc.communicate()[1][-2000:])
            time.sleep(0.02)
        asyncio.run(_loop_run(view)())  # the run starts once the client listens: its run_start event is seen
        out_text, err = proc.communicate(timeout=150)
    finally:
        view.close()
    assert proc.returncode == 0, err[-2000:]
    import json

    out = json.loads(out_text.strip().splitlines()[-1])
    assert out["opened"] and out["error"] is None and out["errors"] == []
    assert {t: c["schema"] for t, c in out["channels"].items()} == CHANNELS
    assert all(c["messages"] >= 1 for c in out["channels"].values()), out["channels"]
    assert out["samples"][topics.EVENTS]["kind"] == "run_start"
    assert out["samples"][topics.TRANSFORMS]["transforms"][0]["child_frame_id"] == topics.TCP_FRAME


def test_the_clients_default_subprotocol_is_refused():
    view = _view()
    try:
        out = node_json("ws_client.mjs", view.url, "foxglove.websocket.v1", 1, 20)
    finally:
        view.close()
    assert not out["opened"] and out["error"] == "HTTP 400"
