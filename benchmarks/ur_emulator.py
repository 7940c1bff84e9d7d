"""Issue 27: the real robot seam, measured against the emulated UR controller.

pip's ur_rtde (RTDEControlInterface / RTDEReceiveInterface) talks to
``cohaptics.uremu`` (in its own process, on its own loopback address) on
this loaded 2-core machine. These rows say what the emulator and the host
loop achieve here; they are not a real controller's figures (a UR runs its
500 Hz on a real-time kernel) and they are not pass/fail:

* RTDE rate: distinct controller timestamps ur_rtde received per second of
  host time, against the 500 Hz (e-Series) / 125 Hz (CB3) recipe rate; the
  emulator's late periods (it ran them after their time) in the note;
* missed cycles: a host loop at 100 Hz and at 500 Hz doing what the live
  loop does to the robot (read the state, kick the watchdog, speedJ),
  cycles that started more than one period late, per 1000;
* speedJ -> state: from rest, host time from a speedJ call until ur_rtde's
  received ``actual_qd`` is non-zero (the controller carried it out and a
  data package came back); baseline: two controller periods (one to act,
  one to report), the floor on any controller.

The back-end runs with loose link limits here (watchdog 1 Hz, states up to
10 s old): the rows measure; tests/robot checks the limits.
"""

from __future__ import annotations

import os
import time

import numpy as np

from .common import Row, median

SPEEDJ = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0]


def _free_host() -> str:
    import socket

    from cohaptics.uremu import PORTS

    for last in range(60, 250):
        host = "127.0.77.%d" % last
        try:
            for port in PORTS:
                s = socket.socket()
                try:
                    s.bind((host, port))
                finally:
                    s.close()
            return host
        except OSError:
            continue
    raise RuntimeError("no free loopback address for the emulated controller")


def _rate_row(recv, ctl, series: str, hz: float, seconds: float, load: dict) -> Row:
    seen, t0 = set(), time.monotonic()
    late0 = ctl.stats()["late_ticks"]
    while time.monotonic() - t0 < seconds:
        seen.add(recv.getTimestamp())
        time.sleep(0.0002)
    span = time.monotonic() - t0
    got = len(seen) / span
    late = ctl.stats()["late_ticks"] - late0
    return Row(27, "RTDE data rate, %s (against the emulator)" % series, got, "Hz", hz,
               "recipe rate", got / hz, note="%d periods run late by the emulator in %.1f s; measured against "
               "the emulator on this machine, not a controller" % (late, span), load=dict(load))


def _loop_row(backend, hz: float, seconds: float, load: dict) -> Row:
    period = 1.0 / hz
    n = max(10, int(seconds * hz))
    missed, next_t = 0, time.monotonic()
    qd = np.zeros(6)
    for _ in range(n):
        now = time.monotonic()
        if now - next_t > period:
            missed += 1
            next_t = now
        backend.read_state()
        backend.apply(qd, period)
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
    backend.stop()
    per_k = 1000.0 * missed / n
    return Row(27, "host loop %g Hz via ur_rtde: missed cycles (against the emulator)" % hz, per_k, "per 1000",
               None, "", None, note="%d of %d cycles started > 1 period late; load 1 min %.2f" %
               (missed, n, os.getloadavg()[0]), load=dict(load))


def _latency_row(backend, repeats: int, period: float, load: dict) -> Row:
    lat = []
    for _ in range(repeats):
        backend.stop()
        while np.any(backend.read_state().qd):
            backend.kick_watchdog()
            time.sleep(0.001)
        t0 = time.perf_counter()
        backend.speedj(np.array(SPEEDJ), 0.01)
        while not backend.receive.getActualQd()[0]:
            time.sleep(0.0001)  # ur_rtde's receive thread fills it
        lat.append((time.perf_counter() - t0) * 1000.0)
        backend.stop()
    floor = 2 * period * 1000.0
    ours = median(lat)
    return Row(27, "speedJ -> state reflecting it, p50 (against the emulator)", ours, "ms", floor,
               "two controller periods", floor / ours if ours > 0 else None, ours_min=min(lat), baseline_min=floor,
               note="%d repeats from rest; max %.2f ms" % (repeats, max(lat)), load=dict(load))


def rows(quick: bool = False) -> list[Row]:
    from cohaptics.robot.rtde import LinkPolicy, URRTDEBackend
    from cohaptics.uremu import ControllerConfig
    from cohaptics.uremu.process import ControllerProcess

    load = {"start": list(os.getloadavg())}
    out: list[Row] = []
    seconds = 0.5 if quick else 5.0
    for series in ("e-series", "cb3"):
        cfg = ControllerConfig(series=series)
        host = _free_host()
        with ControllerProcess(host, cfg) as ctl:
            # Loose link limits: these rows measure, a stale state or a slow
            # kick on this loaded machine must not end them (tests/robot
            # checks the limits themselves).
            backend = URRTDEBackend(host, watchdog_hz=1.0, link=LinkPolicy(max_state_age_periods=1000))
            try:
                load["end"] = list(os.getloadavg())
                out.append(_rate_row(backend.receive, ctl, series, cfg.rate_hz, seconds, load))
                if series == "e-series":
                    for hz in (100.0, 500.0):
                        out.append(_loop_row(backend, hz, seconds, load))
                    out.append(_latency_row(backend, 5 if quick else 50, 1.0 / cfg.rate_hz, load))
            finally:
                backend.close()
    load["end"] = list(os.getloadavg())
    for r in out:
        r.load = dict(load)
    return out
