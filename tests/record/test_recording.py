"""The MCAP recorder and reader: schemas, a simulated run recorded then read
back with the mcap library's own reader (every message decoded with its
schema: JSON against its JSON Schema, protobuf through the embedded
descriptor), runs kept apart in time, the bounded never-blocking queue, a
writer failure dropped by the telemetry fan-out, a recording killed
(kill -9) mid-run reopened with a clear note, and flat memory over a 600 s
run. (The independent TypeScript reader: tests/js, test_js_readers.py.)"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from cohaptics.record import McapRecorder, RecorderError, read_recording
from cohaptics.record import schemas as S
from cohaptics.liveview import topics
from cohaptics.sim.recorded import trace_from_run
from cohaptics.sim.runner import run_exp3
from cohaptics.sim.scenarios import Exp3Scenario
from cohaptics.telemetry import Cycle, Event, Telemetry

ROOT = Path(__file__).resolve().parents[2]
SHORT = Exp3Scenario().replace(max_time=3.0)  # 300 steps: the worker is near the robot from the start


def test_every_json_schema_is_valid_json_schema():
    jsonschema.Draft202012Validator.check_schema(json.loads(S.analysis_schema()))
    for schema in (topics.CONTROL_SCHEMA, topics.DEVICE_SCHEMA, topics.EVENT_SCHEMA):
        jsonschema.Draft202012Validator.check_schema(schema)
    # the analysis channel carries every row field
    assert set(json.loads(S.analysis_schema())["properties"]) == {"n"} | {name for name, _, _ in S.ROW}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    rec = McapRecorder(path)
    tr = run_exp3("with", 4, SHORT, recorder=rec)
    rec.close()
    return path, tr


def test_recorded_run_keeps_no_steps_in_memory(recorded):
    _, tr = recorded
    assert tr.n == 300 and tr.t.size == 0 and tr.tcp.size == 0  # the file has them, not the trace


def _protobuf_class(schema):
    """The message class of a protobuf schema, built from its embedded FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _decoded(path):
    """topic -> [(log_time, decoded message)], every message decoded with its own schema."""
    seen, classes = {}, {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        for schema, channel, message in reader.iter_messages():
            if schema.encoding == "protobuf":
                assert channel.message_encoding == "protobuf"
                cls = classes.setdefault(schema.id, _protobuf_class(schema))
                msg = cls.FromString(message.data)
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                msg = json.loads(message.data)
                jsonschema.validate(msg, json.loads(schema.data))
            seen.setdefault(channel.topic, []).append((message.log_time, msg))
    return seen


def test_every_message_is_on_the_live_views_channels_and_decodes_with_its_schema(recorded):
    path, _ = recorded
    seen = _decoded(path)
    assert set(seen) == {topics.SCENE, topics.TRANSFORMS, topics.CONTROL, topics.DEVICE, topics.EVENTS,
                         S.ANALYSIS_TOPIC}
    for topic in (topics.CONTROL, topics.DEVICE, topics.TRANSFORMS):  # one message per sample
        assert len(seen[topic]) == 300, topic
    assert 25 <= len(seen[topics.SCENE]) <= 35  # 3 s at the recorder's 10 Hz
    assert sum(m["n"] for _, m in seen[S.ANALYSIS_TOPIC]) == 300
    for topic, msgs in seen.items():
        times = [lt for lt, _ in msgs]
        assert times == sorted(times), topic  # one monotonic clock
    for lt, tf in seen[topics.TRANSFORMS]:  # stamped at their log time: the 3D panel finds them as it plays
        stamp = tf.transforms[0].timestamp
        assert stamp.seconds * 10**9 + stamp.nanos == lt and tf.transforms[0].child_frame_id == topics.TCP_FRAME
    control = [m for _, m in seen[topics.CONTROL]]
    assert all(m["d_ro"] is None or 0.0 <= m["d_ro"] < 5.0 for m in control)
    run = read_recording(path).runs[0]  # the plotted numbers are the analysed ones
    assert [m["branch_code"] for m in control] == run.col("branch").astype(int).tolist()
    d = run.col("d")
    np.testing.assert_allclose([np.nan if m["d_ro"] is None else m["d_ro"] for m in control],
                               np.where(np.isfinite(d), d, np.nan), rtol=1e-8)
    kinds = [m["kind"] for _, m in seen[topics.EVENTS]]
    assert kinds[0] == "run_start" and kinds[-1] == "run_end"


def test_runs_of_one_file_have_their_own_time_ranges(tmp_path):
    path = tmp_path / "two.mcap"
    rec = McapRecorder(path)
    for seed in (0, 1):
        run_exp3("with", seed, SHORT.replace(max_time=1.0), recorder=rec)
    rec.close()
    seen = _decoded(path)
    starts = [lt for lt, m in seen[topics.EVENTS] if m["kind"] == "run_start"]
    ends = [lt for lt, m in seen[topics.EVENTS] if m["kind"] == "run_end"]
    assert len(starts) == 2 and ends[0] < starts[1]
    control = [lt for lt, _ in seen[topics.CONTROL]]
    assert len(control) == 200 and max(control[:100]) < starts[1] <= min(control[100:])


def test_recording_read_back_equals_the_in_memory_trace(recorded):
    path, _ = recorded
    ref = run_exp3("with", 4, SHORT)  # same seed, nothing recorded: the arrays in memory
    rec = read_recording(path)
    assert rec.complete and rec.note == "" and len(rec.runs) == 1
    tr = trace_from_run(rec.runs[0])
    for name in ("t", "tcp", "hand", "d", "branch", "label", "sp_pos_mm", "sp_depth_mm", "sp_slot", "r_pos_mm",
                 "r_depth_mm", "r_m1", "r_m2"):
        np.testing.assert_array_equal(getattr(tr, name), getattr(ref, name), err_msg=name)
    assert json.dumps(tr.info, sort_keys=True) == json.dumps(ref.info, sort_keys=True)  # NaN-safe
    assert tr.frames_sent == ref.frames_sent and tr.task_time is ref.task_time or np.isnan(tr.task_time)
    every10 = read_recording(path, log_hz=True).runs[0]
    assert every10.stride == 10 and len(every10.col("t")) == 30
    np.testing.assert_array_equal(trace_from_run(every10).log(10.0)["d"], ref.log(10.0)["d"])


def _cycle(t):
    z = np.zeros(6)
    return Cycle(t, time.time(), z, np.eye(4), np.zeros((1, 3)), None, True, None, "position", z, np.array([0.5]))


def test_a_full_queue_drops_batches_and_never_blocks_the_loop(tmp_path, monkeypatch):
    rec = McapRecorder(tmp_path / "slow.mcap", batch=2, max_pending=3)
    gate = threading.Event()
    real = rec._write_batch
    monkeypatch.setattr(rec, "_write_batch", lambda *a: (gate.wait(30), real(*a)))  # a disk that stalls
    rec.event(Event(0.0, time.time(), "run_start", {"n_points": 1}))
    for k in range(40):
        rec.cycle(_cycle(k * 0.01))  # returns at once although nothing is written
    assert rec.dropped_batches >= 15
    gate.set()
    rec.close()
    assert read_recording(tmp_path / "slow.mcap").complete


def test_a_failing_recorder_is_dropped_by_the_telemetry_with_a_warning(tmp_path, monkeypatch, capsys):
    rec = McapRecorder(tmp_path / "full.mcap", batch=1)
    monkeypatch.setattr(rec, "_write_batch", lambda *a: (_ for _ in ()).throw(OSError(28, "No space left on device")))
    tel = Telemetry([rec])
    tel.event(Event(0.0, time.time(), "run_start", {"n_points": 1}))
    for k in range(2000):  # until the writer thread has failed and the next call reports it
        tel.cycle(_cycle(k * 0.01))
        if not tel:
            break
        time.sleep(0.005)
    assert not tel and "No space left" in tel.dropped[0]
    assert "dropped" in capsys.readouterr().err
    with pytest.raises(RecorderError):
        rec.close()


def test_an_unwritable_path_is_one_clear_error(tmp_path):
    with pytest.raises(RecorderError, match="cannot write the recording"):
        McapRecorder(tmp_path / "no" / "such" / "dir.mcap")


KILLED = """
import sys
from cohaptics.record import McapRecorder
from cohaptics.sim.runner import run_exp3
rec = McapRecorder(sys.argv[1])
print("recording", flush=True)
run_exp3("with", 0, recorder=rec)  # ~100 simulated s: killed long before the end
"""


def test_a_recording_killed_mid_run_reopens_with_a_clear_note(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILLED, str(path)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "recording"
        deadline = time.monotonic() + 120
        while path.stat().st_size < 200_000 and time.monotonic() < deadline:  # a few chunks flushed
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    rec = read_recording(path)
    assert rec.truncated and not rec.complete
    assert "cut short" in rec.note and "killed or crashed" in rec.note and "last complete chunk" in rec.note
    run = rec.runs[0]
    assert run.summary is None and run.steps >= 100 and run.steps % S.BATCH == 0  # whole batches only
    assert np.all(np.diff(run.col("t")) > 0)


RSS = """
import os, sys, time
import numpy as np
from cohaptics.record import McapRecorder
from cohaptics.telemetry import Cycle, Event

def rss():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

rec = McapRecorder(sys.argv[1], max_pending=100000)  # nothing dropped: every row is written
rec.event(Event(0.0, time.time(), "run_start", {"n_points": 1}))
z, pose = np.zeros(6), np.eye(4)
samples = []
for k in range(60000):  # 600 s at 100 Hz
    t = k * 0.01
    rec.cycle(Cycle(t, time.time(), z + t, pose, np.array([[0.5, 0.1 * np.sin(t), 0.3]]), None, True, None,
                    "collision_I", z, np.array([0.4])))
    if k % 50 == 49:
        rec.event(Event(t, time.time(), "status", {"state": 1, "position_mm": 10.0, "depth_mm": 1.0}))
    if k % 100 == 99:  # a real loop gives the writer 1 s per batch: no backlog builds up
        while rec._q.qsize():
            time.sleep(0.001)
    if k % 6000 == 5999:
        samples.append(rss())
rec.close()
print(samples[1], samples[-1], rec.dropped_batches)
"""


def test_memory_stays_flat_over_a_600_s_run_with_recording(tmp_path):
    """RSS after 60 s against after 600 s of 100 Hz cycles (status events
    every 0.5 s, which used to flush a chunk each): at most 2 MB more."""
    path = tmp_path / "long.mcap"
    out = subprocess.run([sys.executable, "-c", RSS, str(path)], capture_output=True, text=True, cwd=ROOT,
                         timeout=900, check=True).stdout.split()
    at_60, at_600, dropped = int(out[0]), int(out[1]), int(out[2])
    assert dropped == 0
    assert at_600 - at_60 <= 2 << 20, "RSS grew %d kB from 60 s to 600 s" % ((at_600 - at_60) // 1024)
    assert read_recording(path).runs[0].steps == 60000


def _layout_paths():
    """(topic, field path) of every message path the shipped layout plots or shows."""
    import re

    from cohaptics.liveview.layout import layout_json

    found = re.findall(r'"(/cohaptics/[a-z]+)((?:\.[a-z_0-9]+)*)"', layout_json())
    return sorted({(topic, path.lstrip(".")) for topic, path in found})


def test_the_shipped_layout_finds_every_path_it_plots_in_a_recording(recorded):
    """What the layout plots exists in a recording (so it opens one as a live run): every
    topic, and every field path in the JSON messages, as a number, bool or string."""
    path, _ = recorded
    seen = _decoded(path)
    paths = _layout_paths()
    assert {t for t, _ in paths} >= {topics.SCENE, topics.CONTROL, topics.DEVICE, topics.EVENTS}
    for topic, field in paths:
        assert topic in seen, topic
        if not field or topic == topics.SCENE:
            continue
        values = []
        for _, msg in seen[topic]:
            v = msg
            for key in field.split("."):
                v = v.get(key) if isinstance(v, dict) else None
            values.append(v)
        assert any(isinstance(v, (int, float, bool, str)) for v in values), (topic, field)
