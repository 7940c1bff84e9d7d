#!/usr/bin/env python3
"""Round-trip latency over the pseudo-terminal: setpoint written -> status back.

Runs the emulated RecyGlide (firmware under the MicroPython unix port by
default, ``--backend cpython`` for the in-process one) on a real pty and
drives it with the SDK's serial transport (pyserial), then prints p50/p99 in
ms for:

  raw pty echo        baseline: a 24-byte envelope written to the pty and
                      echoed back by a thread on the other side (no firmware,
                      no SDK): the floor the pty and the event loop impose.
  GET_STATUS          baseline: request -> status reply through SDK and
                      firmware (envelope, CRC, dispatch, reply).
  setpoint+GET_STATUS a SETPOINT immediately followed by GET_STATUS; time
                      until the reply that shows the new position. This is
                      the device's reaction time to a setpoint.
  setpoint->push      a SETPOINT alone; time until the first *pushed* status
                      event carrying its sequence number, with
                      status_period_ms = 10. The device pushes status from its
                      10 ms tick, so this adds up to one tick of phase delay:
                      it is what a host that only listens would see.

and each one's ratio to the GET_STATUS baseline, all measured in the same run.
Latency is host-clock time (``loop.time()``) from just before the write to the
arrival of the decoded event. The emulator is a desktop process, not an
ESP32, and the pty has no baud-rate limit: the figures show the SDK and
protocol overhead, not what BLE or a 115200-baud UART adds.

    python tools/bench_roundtrip.py [-n 500] [--backend micropython|cpython]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import select
import sys
import threading
import time
import tty

import numpy as np

import cohaptics_protocol as P
from cohaptics.device import connect
from cohaptics.device.pty_emulator import PtyEmulator


def pct(xs: list) -> tuple:
    a = np.asarray(xs) * 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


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


async def sdk_runs(path: str, n: int) -> dict:
    dev = await connect("serial:" + path, timeout=2.0)
    loop = asyncio.get_running_loop()
    res = {"GET_STATUS": [], "setpoint+GET_STATUS": [], "setpoint->push": []}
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
            dev.transport.send_nowait(P.encode_setpoint(dev._next_seq(), int(pos * 100), 10, P.VIB_KEEP))
            st = await dev.get_status()
            assert st.position_mm == pos, (st.position_mm, pos)
            res["setpoint+GET_STATUS"].append(st.received - t0)
        await dev.set_config("status_period_ms", 10)
        for i in range(n):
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
            res["setpoint->push"].append(st.received - t0)
            await asyncio.sleep(0.003 * (i % 4))  # vary the phase against the 10 ms tick
        await dev.set_config("status_period_ms", 100)
    finally:
        await dev.close()
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=500, help="samples per measurement (default %(default)s)")
    ap.add_argument("--backend", choices=("micropython", "cpython"), default="micropython")
    args = ap.parse_args()
    print("round trip over a pseudo-terminal, firmware backend: %s, %d samples each" % (args.backend, args.n))
    print("python %s on %s" % (sys.version.split()[0], sys.platform))
    echo = raw_echo(args.n)
    with PtyEmulator(args.backend) as emu:
        res = asyncio.run(sdk_runs(emu.path, args.n))
    base50, base99 = pct(res["GET_STATUS"])
    rows = [("raw pty echo", echo)] + list(res.items())
    print("%-22s %9s %9s %14s" % ("measurement", "p50 ms", "p99 ms", "p50 vs GET_STATUS"))
    for name, xs in rows:
        p50, p99 = pct(xs)
        print("%-22s %9.3f %9.3f %13.2fx" % (name, p50, p99, p50 / base50))
    return 0


if __name__ == "__main__":
    sys.exit(main())
