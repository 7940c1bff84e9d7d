"""LSL outlets, in-process: a real run_live loop (simulated robot and hand,
the emulated RecyGlide) feeds the outlets; inlets on another thread resolve
the streams and pull samples, which must be the loop's own values at the
loop's own times. liblsl is confined to loopback by LSLAPICFG
(cohaptics.lsl.LOOPBACK_CONFIG): no multicast leaves the machine."""

import asyncio
import math
import os
import tempfile
import threading

import numpy as np
import pytest

from cohaptics.lsl import LOOPBACK_CONFIG, STREAMS, open_lsl

# liblsl reads its configuration once per process, at first use: set it
# before pylsl is imported anywhere in this process.
_CFG_DIR = tempfile.mkdtemp(prefix="cohaptics-lsl-")
_CFG = os.path.join(_CFG_DIR, "lsl_api.cfg")
with open(_CFG, "w") as f:
    f.write(LOOPBACK_CONFIG)
os.environ["LSLAPICFG"] = _CFG

pylsl = pytest.importorskip("pylsl", reason="needs the lsl extra")

from cohaptics.device import connect  # noqa: E402
from cohaptics.live import ControllerClock, GoalCycler, LiveHooks, LiveSpec, default_goals, open_tracker, run_live  # noqa: E402
from cohaptics.robot.sim import SimRobot  # noqa: E402
from cohaptics.telemetry import Telemetry  # noqa: E402


class _Keep:
    def __init__(self):
        self.cycles = []

    def cycle(self, c):
        self.cycles.append((c.t, c.tcp.copy(), np.array(c.points), c.branch, np.array(c.d_ro)))

    def event(self, e):
        pass

    def close(self):
        pass


def _pull(source_prefix, got, ready, enough=20):
    """Resolve our five streams (by source id), open inlets, pull samples."""
    inlets = {}
    for what in STREAMS:
        found = pylsl.resolve_byprop("source_id", "%s.%s" % (source_prefix, what), 1, 15.0)
        assert found, "stream %s not resolved" % what
        inlets[what] = pylsl.StreamInlet(found[0])
        inlets[what].open_stream(10.0)
    for what in STREAMS:
        got[what] = []
    ready.set()
    while any(len(got[w]) < (1 if w == "branch" else enough) for w in STREAMS):
        for what, inlet in inlets.items():
            sample, ts = inlet.pull_sample(0.05)
            if sample is not None:
                got[what].append((ts, sample))


async def _run(lsl, keep, ready):
    robot = SimRobot()
    points = default_goals(robot)
    clock = ControllerClock()
    tracker = open_tracker("sim", sim_center=points[0], clock=clock)
    device = await connect("emu:")
    tel = Telemetry([keep, lsl])
    stop = asyncio.Event()
    try:
        # the outlets exist from the first cycle on; run until the inlets are up, then 1 s more
        async def stopper():
            while not ready.is_set():
                await asyncio.sleep(0.01)
            await asyncio.sleep(1.0)
            stop.set()
        task = asyncio.ensure_future(stopper())
        await run_live(robot, tracker, device, goals=GoalCycler(points), clock=clock.tick, stop=stop,
                       spec=LiveSpec(duration=30.0), hooks=LiveHooks(telemetry=tel))
        await task
    finally:
        await device.close()
        tracker.close()


def test_lsl_outlets_carry_the_loop_state_to_inlets_on_loopback():
    prefix = "cohaptics-test-%d" % os.getpid()
    lsl = open_lsl(100.0, prefix=prefix, source_id=prefix)
    keep, got, ready, errors = _Keep(), {}, threading.Event(), []

    def reader():
        try:
            _pull(prefix, got, ready)
        except BaseException as e:  # noqa: BLE001 - reported by the main thread
            errors.append(e)
            ready.set()

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        asyncio.run(_run(lsl, keep, ready))
        th.join(20.0)
    finally:
        lsl.close()
    assert not errors, errors
    assert not th.is_alive(), "the inlets did not get enough samples"
    offset = lsl.stamp(0.0)
    by_t = {round(t, 6): c for c, t in ((c, c[0]) for c in keep.cycles)}
    for ts, tcp in got["tcp"]:
        c = by_t[round(ts - offset, 6)]  # the timestamp is the loop's time of that cycle
        assert np.allclose(tcp, c[1], atol=1e-5)
    for ts, sample in got["hand"]:
        c = by_t[round(ts - offset, 6)]
        assert len(sample) == 3 and np.allclose(sample, c[2].ravel(), atol=1e-5, equal_nan=True)
    for ts, (d,) in got["d_ro"]:
        c = by_t[round(ts - offset, 6)]
        finite = c[4][np.isfinite(c[4])]
        assert (math.isnan(d) and not finite.size) or d == pytest.approx(float(finite.min()), abs=1e-5)
    ts, (branch,) = got["branch"][0]
    assert branch == by_t[round(ts - offset, 6)][3]
    assert len(got["cues"][-1][1]) == 8


def test_lsl_missing_extra_is_one_line(monkeypatch):
    import importlib.util

    from cohaptics.extras import MissingExtraError

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pylsl" else real(name, *a))
    with pytest.raises(MissingExtraError) as err:
        open_lsl(100.0)
    assert "\n" not in str(err.value) and "cohaptics[lsl]" in str(err.value)
