"""Recordings read by Foxglove's own TypeScript reader (@mcap/core with
@mcap/support, run with node; tests/js): every message of a simulated and
of a real (`cohaptics run --record`) recording decoded with its schema,
protobuf through the embedded descriptor, JSON against its JSON Schema,
and the channel and message counts those of the mcap library's reader."""

import collections

import pytest
from mcap.reader import make_reader

from cohaptics.cli import main
from cohaptics.liveview import topics
from cohaptics.record import McapRecorder
from cohaptics.record import schemas as S
from cohaptics.sim.runner import run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from js.run import node_json

VIEW_TOPICS = {topics.SCENE, topics.TRANSFORMS, topics.CONTROL, topics.DEVICE, topics.EVENTS}
SCHEMAS = {topics.SCENE: "foxglove.SceneUpdate", topics.TRANSFORMS: "foxglove.FrameTransforms",
           topics.CONTROL: "cohaptics.Control", topics.DEVICE: "cohaptics.Device", topics.EVENTS: "cohaptics.Event",
           S.ANALYSIS_TOPIC: S.ANALYSIS_SCHEMA_NAME}


def _counts(path):
    with open(path, "rb") as fh:
        return dict(collections.Counter(ch.topic for _, ch, _ in make_reader(fh).iter_messages()))


def _check(path):
    out = node_json("decode_mcap.mjs", path)
    assert out["errors"] == []
    assert set(out["channels"]) == VIEW_TOPICS | {S.ANALYSIS_TOPIC}
    assert {t: c["schema"] for t, c in out["channels"].items()} == SCHEMAS
    assert {t: c["messages"] for t, c in out["channels"].items()} == _counts(path)
    print("@mcap/core read %s: %d channels, %d messages: %s" % (
        path.name, len(out["channels"]), out["messages"],
        ", ".join("%s %d" % (t, c["messages"]) for t, c in sorted(out["channels"].items()))))
    return out


def test_typescript_reader_decodes_every_message_of_a_simulated_recording(tmp_path):
    path = tmp_path / "sim.mcap"
    rec = McapRecorder(path)
    run_exp3("with", 0, Exp3Scenario().replace(max_time=3.0), recorder=rec)
    rec.close()
    out = _check(path)
    assert out["channels"][topics.CONTROL]["messages"] == 300  # one per 10 ms cycle
    tf = out["samples"][topics.TRANSFORMS]["transforms"]
    assert tf[0]["parent_frame_id"] == "base" and tf[0]["child_frame_id"] == topics.TCP_FRAME
    assert {e["id"] for e in out["samples"][topics.SCENE]["entities"]} >= {"robot", "tcp"}


def test_typescript_reader_decodes_every_message_of_a_real_run(tmp_path):
    path = tmp_path / "live.mcap"
    assert main(["run", "--robot", "sim", "--mocap", "sim", "--device", "emu:", "--duration", "2",
                 "--record", str(path)]) == 0
    out = _check(path)
    device = out["samples"][topics.DEVICE]
    cycles = out["channels"][topics.CONTROL]["messages"]
    assert device["link"] == "up" and cycles > 100
    # STATUS events between the cycles do not split the analysis batches: one message per 100 rows
    assert out["channels"][S.ANALYSIS_TOPIC]["messages"] <= cycles // S.BATCH + 2
