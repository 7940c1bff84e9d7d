"""The recorder keeps only robot states it can verify, in order, and hands
each to its sinks; a failing sink is dropped, the record goes on."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("zenoh")

from cohaptics.cell.bus import KIND_HEALTH, KIND_STATE, BusConfig, Keys, Sealer, encode_state  # noqa: E402
from cohaptics.cell.recorder import RecorderNode  # noqa: E402
from cohaptics.mocap.pose_auth import TrackerKey  # noqa: E402


KX = Keys("cell").state("r0")


def _body(t, d0):
    return encode_state({"t": t, "tcp": [0.1, 0.2, 0.3], "links": [[0.0] * 3] * 7, "v_tcp": [0.0] * 3,
                         "branch": "collision_I", "stop": False,
                         "workers": {"w0": {"d": d0, "mode": None}, "w1": {"d": None, "mode": "protective_stop"}}})


class ListSink:
    def __init__(self):
        self.got = []

    def write(self, key, t, body):
        self.got.append((key, t, body["branch"]))


class BadSink:
    def write(self, key, t, body):
        raise OSError("disk full")


def _recorder(key, sinks=()):
    bus = BusConfig(connect=("tcp/127.0.0.1:9",))  # never started: take() needs no bus
    return RecorderNode(bus, Keys("cell"), {"r0": key}, ["w0", "w1"], t0=100.0, sinks=sinks)


def test_recorder_keeps_verified_states_and_refuses_the_rest():
    key, other = TrackerKey.generate("robot.r0"), TrackerKey.generate("robot.r0")
    good, forger = Sealer(key), Sealer(other)
    sink = ListSink()
    rec = _recorder(key, [sink, BadSink()])
    first = good.seal(KIND_STATE, KX, _body(100.5, 0.4))
    with pytest.warns(UserWarning, match="disk full"):
        assert rec.take("r0", first) is not None
    assert rec.take("r0", first) is None  # replayed counter
    assert rec.take("r0", forger.seal(KIND_STATE, KX, _body(100.6, 0.01))) is None  # not r0's key
    assert rec.take("r0", good.seal(KIND_HEALTH, KX, _body(100.7, 0.01))) is None  # wrong kind
    assert rec.take("r9", good.seal(KIND_STATE, Keys("cell").state("r9"), _body(100.8, 0.01))) is None  # not in the roster
    other_cell = Keys("cellB").state("r0")
    assert rec.take("r0", good.seal(KIND_STATE, other_cell, _body(100.9, 0.01))) is None  # signed for cell B
    assert rec.take("r0", good.seal(KIND_STATE, KX, _body(101.0, 0.2))) is not None
    assert sum(rec.refused.values()) == 5
    log = rec.log()
    tr = log.robots["r0"]
    assert tr.t.tolist() == [0.5, 1.0]  # on the cell clock (t0 = 100)
    assert tr.d[:, 0].tolist() == [0.4, 0.2] and all(math.isnan(v) for v in tr.d[:, 1])
    assert [g[2] for g in sink.got] == ["collision_I", "collision_I"]
    assert len(rec.sinks) == 1  # the failing sink was dropped
    assert log.info["refused"] == rec.refused
