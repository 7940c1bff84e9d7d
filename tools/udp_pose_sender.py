#!/usr/bin/env python3
"""Send simulated hand poses over UDP, for tests of `cohaptics run --mocap udp:...`.

With --key-file (a tracker key from `cohaptics keys tracker new NAME --out
FILE`) every packet is signed: format CHP3, 81 bytes (protocol/PROTOCOL.md,
Pose stream; cohaptics.mocap.pose_auth.PoseSender). The sender answers the
receivers' signed challenges: each receiver (--host/--port, every --also,
and any that challenges it) gets its own packet echoing its newest
challenge, from which it bounds the pose's true age. Without it the packets are unauthenticated CHP1
(cohaptics/mocap/sources.py, 44 bytes, 45 with --tracker-id), which the
receiver takes on loopback only. The hand moves on a horizontal circle;
packets are stamped with time.monotonic() so `timestamps="source"` also works
on the same machine.

    python tools/udp_pose_sender.py --port 7700 --duration 10
    python tools/udp_pose_sender.py --host 10.0.0.5 --port 9870 --key-file hand.key
    python tools/udp_pose_sender.py --port 9870 --also 10.0.0.6:9870 --key-file hand.key  # two receivers
    python tools/udp_pose_sender.py --port 7700 --nan-every 500   # tracking-loss drill

Sends to 127.0.0.1 unless --host is given. Stops after --duration seconds
(default 10) or Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import time

from cohaptics.errors import CohapticsError
from cohaptics.mocap.pose_auth import PoseSender, TrackerKey
from cohaptics.mocap.sources import encode_packet


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=7700, help="destination UDP port (default %(default)s)")
    p.add_argument("--host", default="127.0.0.1", help="destination address (default %(default)s)")
    p.add_argument("--rate", type=float, default=500.0, help="packets per second (default %(default)s: 2 ms)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds to send (default %(default)s)")
    p.add_argument("--center", type=float, nargs=3, default=(0.6, 0.0, 0.2), metavar=("X", "Y", "Z"),
                   help="circle centre in metres (default 0.6 0.0 0.2)")
    p.add_argument("--radius", type=float, default=0.15, help="circle radius in metres (default %(default)s)")
    p.add_argument("--circle-period", type=float, default=4.0, help="seconds per lap (default %(default)s)")
    p.add_argument("--tracker-id", type=int, default=None, help="append this tracker id (0..255)")
    p.add_argument("--key-file", metavar="FILE",
                   help="tracker key file: sign every packet (CHP2); see 'cohaptics keys tracker new'")
    p.add_argument("--also", action="append", default=[], metavar="HOST:PORT",
                   help="another receiver (CHP3 only; repeat for more)")
    p.add_argument("--nan-every", type=int, default=0, metavar="N",
                   help="send a NaN position (tracking lost) every N packets (default: never)")
    args = p.parse_args(argv)
    if args.rate <= 0 or args.duration < 0 or args.circle_period <= 0:
        p.error("--rate and --circle-period must be > 0, --duration >= 0")
    if args.tracker_id is not None and not 0 <= args.tracker_id <= 255:
        p.error("--tracker-id must be 0..255")

    if args.also and not args.key_file:
        p.error("--also needs --key-file (CHP1 goes to one loopback receiver)")
    signer = None
    if args.key_file:
        try:
            extra = [(h, int(port)) for h, _, port in (a.rpartition(":") for a in args.also)]
            signer = PoseSender(TrackerKey.load(args.key_file), [(args.host, args.port)] + extra)
        except ValueError:
            p.error("--also takes HOST:PORT, got %s" % " ".join(args.also))
        except CohapticsError as e:
            p.error(str(e))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent, code = [0], 0
    try:
        _send_circle(args, signer, sock, sent)
    except KeyboardInterrupt:  # Ctrl-C: the summary, then 130
        code = 130
    finally:
        sock.close()
        if signer is not None:
            signer.close()
    if signer is not None:
        print("sent %d CHP3 poses (%d datagrams), answered %d challenges" % (sent[0], signer.sent, signer.challenges),
              file=sys.stderr)
    else:
        print("sent %d CHP1 packets to %s:%d" % (sent[0], args.host, args.port), file=sys.stderr)
    return code


def _send_circle(args, signer, sock, sent: list) -> None:
    """The hand on its circle at --rate until --duration; sent[0] counts the poses."""
    period = 1.0 / args.rate
    cx, cy, cz = args.center
    t0 = time.monotonic()
    next_t = t0
    seq = 0
    while True:
        now = time.monotonic()
        if now - t0 >= args.duration:
            break
        a = 2.0 * math.pi * (now - t0) / args.circle_period
        pos = (cx + args.radius * math.cos(a), cy + args.radius * math.sin(a), cz)
        if args.nan_every and seq % args.nan_every == args.nan_every - 1:
            pos = (math.nan, math.nan, math.nan)
        # Yaw follows the tangent so the orientation field is exercised too.
        yaw = a + math.pi / 2
        quat = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        if signer is not None:  # answers the receivers' challenges, then signs for each
            signer.send(now, pos, quat, args.tracker_id or 0)
        else:
            sock.sendto(encode_packet(seq, now, pos, quat, args.tracker_id), (args.host, args.port))
        seq += 1
        sent[0] = seq
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.1:  # fell behind (suspended?): do not burst to catch up
            next_t = time.monotonic()

if __name__ == "__main__":
    sys.exit(main())
