#!/usr/bin/env python3
"""Row 4: round trip over a pseudo-terminal to the emulated RecyGlide
(the firmware under the MicroPython unix port), driven by the SDK's serial
transport (pyserial), p50 / p99 in ms.

  raw pty echo        baseline: an envelope-sized write echoed back by a
                      thread on the other side (no firmware, no SDK): the
                      floor the pty and the event loop impose.
  setpoint -> status  a SETPOINT immediately followed by GET_STATUS (one
                      write); time until the status reply that shows the new
                      position: the device's reaction time to a setpoint.
  GET_STATUS          request -> reply alone (envelope, CRC, dispatch).
  setpoint -> push    a SETPOINT alone; time until the first *pushed* status
                      carrying its sequence number with status_period_ms =
                      10. Pushes come from the 10 ms tick, so this adds up
                      to one tick of phase delay: what a host that only
                      listens would see.

Latency is host-clock time from just before the write to the arrival of the
decoded event. The emulator is a desktop process, not an ESP32, and the pty
has no baud-rate limit: the figures are the SDK and protocol overhead, not
what BLE or a 115200-baud UART adds.
"""

from __future__ import annotations

import asyncio
import os
import select
import threading
import time
import tty

import cohaptics_protocol as P
from cohaptics.device import connect
from cohaptics.emu.pty import PtyEmulator

from .common import Row, median, p99


def pct(xs: list) -> tuple:
    """(p50, p99) in ms of latencies in s."""
    ms = [x * 1000.0 for x in xs]
    return median(ms), p99(ms)


def raw_echo(n: int) -> list:
    """Envelope-sized write to a raw pty, echoed by a thread on the master."""
    m, s = os.openpty()
    tty.setraw(s)
    stop = False

    def echo() -> None:
        while not stop:
            r, _, _ = select.select([m], [], [], 0.1)
            if r:
                os.write(m, os.read(m, 4096))

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    env = P.wrap(P.encode_setpoint(1, 1234, 12, 2)) * 1  # ~10 bytes
    env = env + P.wrap(bytes(P.STATUS_LEN))  # plus a status-sized one: ~34 bytes
    out = []
    try:
        for _ in range(n):
            t0 = time.perf_counter()
            os.write(s, env)
            got = 0
            while got < len(env):
                select.select([s], [], [], 1.0)
                got += len(os.read(s, 4096))
            out.append(time.perf_counter() - t0)
    finally:
        stop = True
        t.join(1)
        os.close(m)
        os.close(s)
    return out


async def sdk_runs(path: str, n: int, n_push: int) -> dict:
    dev = await connect("serial:" + path, timeout=2.0)
    loop = asyncio.get_running_loop()
    res: dict = {"GET_STATUS": [], "setpoint -> status": [], "setpoint -> push": []}
    try:
        await dev.set_config("status_period_ms", 1000)  # keep pushes out of the way
        for _ in range(20):
            await dev.get_status()  # warm up
        for _ in range(n):
            t0 = loop.time()
            st = await dev.get_status()
            res["GET_STATUS"].append(st.received - t0)
        for i in range(n):
            pos = 10.0 + (i % 2) * 20.0
            t0 = loop.time()
            dev.transport.send_nowait(P.encode_setpoint(dev._requests.next_seq(), int(pos * 100), 10, P.VIB_KEEP))
            st = await dev.get_status()
            assert st.position_mm == pos, (st.position_mm, pos)
            res["setpoint -> status"].append(st.received - t0)
        await dev.set_config("status_period_ms", 10)
        for i in range(n_push):
            pos = 10.0 + (i % 2) * 20.0
            fut = loop.create_future()
            seq_box = [None]

            def on(st, fut=fut, seq_box=seq_box, pos=pos):
                if not fut.done() and st.seq == seq_box[0] and st.position_mm == pos:
                    fut.set_result(st)

            off = dev.on_status(on)
            t0 = loop.time()
            seq_box[0] = await dev.send_setpoint(pos, 1.0)
            st = await asyncio.wait_for(fut, 2.0)
            off()
            res["setpoint -> push"].append(st.received - t0)
            await asyncio.sleep(0.003 * (i % 4))  # vary the phase against the 10 ms tick
        await dev.set_config("status_period_ms", 100)
    finally:
        await dev.close()
    return res


TARGETS_MS = {"p50": 0.35, "p99": 1.0}  # setpoint -> status (issue 15)


def rows(quick: bool = False) -> list[Row]:
    n, n_push = (50, 20) if quick else (2000, 500)
    echo = raw_echo(n)
    with PtyEmulator("micropython") as emu:
        res = asyncio.run(sdk_runs(emu.path, n, n_push))
    e50, e99 = pct(echo)
    out = []
    for key, label, count in (("setpoint -> status", "setpoint -> status over pty", n),
                              ("GET_STATUS", "GET_STATUS -> status over pty", n),
                              ("setpoint -> push", "setpoint -> pushed status over pty", n_push)):
        q50, q99 = pct(res[key])
        main = key == "setpoint -> status"
        for q, v, b in (("p50", q50, e50), ("p99", q99, e99)):
            lim = TARGETS_MS[q] if main else None
            note = ("%d samples, firmware under the MicroPython unix port; min: the fastest sample; ratio < 1: "
                    "slower than the bare pty%s" % (count, "; includes up to one 10 ms status period of waiting"
                                                    if "push" in key else "")) if q == "p50" else ""
            if lim is not None and v > lim:
                note = (note + "; " if note else "") + "floor: the raw pty echo of the same bytes, %s %.3f ms" % (q, b)
            out.append(Row(4, "%s, %s" % (label, q), v, "ms", b, "raw pty echo of the same bytes, no firmware",
                           b / v, "-" if lim is None else "%s <= %g ms" % (q, lim),
                           None if lim is None else v <= lim, note,
                           ours_min=min(res[key]) * 1000.0, baseline_min=min(echo) * 1000.0))
    return out
