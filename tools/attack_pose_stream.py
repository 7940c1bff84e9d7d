#!/usr/bin/env python3
"""Attack the hand-pose stream of `cohaptics run`'s live loop, on loopback.

Runs ``run_live`` (SimRobot, no haptic device) in this process against a UDP
pose source on 127.0.0.1, fed by a honest tracker bridge in a child process
that holds the real hand still 5 cm from the TCP. After a settling second a
second child process attacks:

  spoof   on-path spoofer: it sees the real sequence number / counter and
          sends a far-away hand with the real value + 8, from the real
          sender's own address (SO_REUSEPORT on loopback).
  blind   blind spoofer: far-away hand, random sequence numbers / counters,
          from its own address.
  flood   as many hostile datagrams as one process can send.

Figures printed per attack: during the attack window, the number of
normal-motion cycles (APF branch "position": the robot follows its task as
if no hand were near) and the TCP path length; for every attack, deadline
misses and the worst control period of the whole run.

    python tools/attack_pose_stream.py                    # all three, CHP1 (no key)
    python tools/attack_pose_stream.py --auth             # the bridge signs (CHP3)
    python tools/attack_pose_stream.py --attack flood --seconds 5

Nothing leaves the machine: every socket is on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import random
import socket
import sys
import time

import numpy as np

ATTACKS = ("spoof", "blind", "flood")
RATE_HZ = 500.0  # honest bridge rate


def _auth_api():
    try:
        from cohaptics.mocap import pose_auth
    except ImportError:  # the code before pose authentication existed
        return None
    return pose_auth


def _sender_socket(bind_port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("127.0.0.1", bind_port))
    return s


def honest_bridge(port, hand, key_bytes, shared_ctr, src_port, stop_at):
    """The real tracker bridge: a still hand at ``hand``, RATE_HZ packets/s."""
    from cohaptics.mocap.sources import encode_packet

    api = _auth_api()
    s = _sender_socket()
    src_port.value = s.getsockname()[1]
    bridge = api.PoseSender(api.TrackerKey.from_bytes(key_bytes), [("127.0.0.1", port)], sock=s) if key_bytes \
        else None
    seq, next_t = 0, time.monotonic()
    while time.monotonic() < stop_at:
        now = time.monotonic()
        if bridge is not None:  # signs, and answers the receiver's challenges (CHP3)
            bridge.send(now, hand)
            shared_ctr.value = bridge.signer.counter
        else:
            s.sendto(encode_packet(seq, now, hand), ("127.0.0.1", port))
            shared_ctr.value = seq
        seq += 1
        next_t += 1.0 / RATE_HZ
        time.sleep(max(0.0, next_t - time.monotonic()))


def _forged(sender_id: bytes, ctr: int, far) -> bytes:
    """A far-away hand without the key: CHP1, or CHP3 (the real sender id, seen
    on the wire) with a random tag."""
    from cohaptics.mocap.sources import encode_packet

    if not sender_id:
        return encode_packet(ctr & 0xFFFFFFFF, time.monotonic(), far)
    api = _auth_api()
    guess = api.TrackerKey(sender_id, os.urandom(32))  # not the key: the tag will not verify
    return api.encode_signed3(guess, ctr, time.monotonic(), far)


def attacker(kind, port, far, sender_id, shared_ctr, src_port, start_at, stop_at, sent):
    """One attack from ``start_at`` to ``stop_at`` (see the module docstring)."""
    rng = random.Random(1)
    s = _sender_socket(src_port.value if kind == "spoof" else 0)
    while time.monotonic() < start_at:
        time.sleep(0.001)
    n = 0
    while time.monotonic() < stop_at:
        ctr = shared_ctr.value + 8 if kind == "spoof" else rng.getrandbits(63 if sender_id else 32)
        pkt = _forged(sender_id, ctr, far)
        try:
            s.sendto(pkt, ("127.0.0.1", port))
            n += 1
        except OSError:  # ENOBUFS under a flood: keep going
            pass
        if kind != "flood":
            time.sleep(1.0 / RATE_HZ)
    sent.value = n


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_attack(kind: str, seconds: float, auth: bool) -> dict:
    """One run: settle 1 s, attack for ``seconds``, settle 0.5 s."""
    from cohaptics.live import GoalCycler, LiveHooks, LiveSpec, default_goals, open_tracker, run_live
    from cohaptics.robot.sim import SimRobot

    robot = SimRobot()
    points = default_goals(robot)
    tcp0 = robot.read_state().tcp_position.copy()
    hand = tuple(tcp0 + np.array([0.05, 0.0, 0.0]))
    far = tuple(tcp0 + np.array([2.0, 0.0, 0.0]))
    port = _free_port()
    api = _auth_api() if auth else None
    key = api.TrackerKey.generate("attack-test") if api else None
    tracker = open_tracker("udp:127.0.0.1:%d" % port, tracker_key=key) if key else \
        open_tracker("udp:127.0.0.1:%d" % port)
    t0 = time.monotonic()
    start_at, stop_at, end_at = t0 + 1.0, t0 + 1.0 + seconds, t0 + 1.5 + seconds
    ctx = mp.get_context("spawn")
    ctr, src, sent = ctx.Value("q", 0), ctx.Value("i", 0), ctx.Value("q", 0)
    bridge = ctx.Process(target=honest_bridge, args=(port, hand, key.to_bytes() if key else b"", ctr, src, end_at))
    bridge.start()
    while src.value == 0:
        time.sleep(0.001)
    sender_id = key.id if key else b""  # public: it is on the wire
    evil = ctx.Process(target=attacker, args=(kind, port, far, sender_id, ctr, src, start_at, stop_at, sent))
    evil.start()
    rec = {"normal": 0, "cycles_in_attack": 0, "path": 0.0, "last_tcp": None, "times": []}

    def on_cycle(out):
        now = time.monotonic()
        rec["times"].append(now)
        if start_at <= now < stop_at:
            rec["cycles_in_attack"] += 1
            rec["normal"] += out.branch.value == "position"
            tcp = robot.read_state().tcp_position.copy()
            if rec["last_tcp"] is not None:
                rec["path"] += float(np.linalg.norm(tcp - rec["last_tcp"]))
            rec["last_tcp"] = tcp

    try:
        stats = asyncio.run(run_live(robot, tracker, None, goals=GoalCycler(points),
                                     spec=LiveSpec(duration=end_at - time.monotonic()),
                                     hooks=LiveHooks(on_cycle=on_cycle)))
    finally:
        evil.join(5)
        bridge.join(5)
        tracker.close()
    periods = np.diff(rec["times"]) if len(rec["times"]) > 1 else np.zeros(1)
    return {"attack": kind, "sent": sent.value, "normal": rec["normal"], "cycles": rec["cycles_in_attack"],
            "path_m": rec["path"], "misses": stats.deadline_misses, "worst_ms": float(periods.max() * 1000),
            "stops": stats.protective_stops, "reason": stats.last_reason}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--attack", choices=ATTACKS + ("all",), default="all")
    p.add_argument("--seconds", type=float, default=4.0, help="attack duration (default %(default)s)")
    p.add_argument("--auth", action="store_true", help="the honest bridge signs its packets (CHP3)")
    args = p.parse_args(argv)
    if args.auth and _auth_api() is None:
        p.error("--auth needs cohaptics.mocap.pose_auth (this code predates it)")
    for kind in ATTACKS if args.attack == "all" else (args.attack,):
        r = run_attack(kind, args.seconds, args.auth)
        print("%-5s %s: %d hostile datagrams (%.0f/s); normal-motion cycles %d/%d, TCP moved %.3f m; "
              "deadline misses %d, worst period %.1f ms; protective-stop cycles %d (last: %s)"
              % (r["attack"], "CHP3" if args.auth else "CHP1", r["sent"], r["sent"] / args.seconds,
                 r["normal"], r["cycles"], r["path_m"], r["misses"], r["worst_ms"], r["stops"], r["reason"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
