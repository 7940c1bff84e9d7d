#!/usr/bin/env python3
"""Antilatency (the paper's tracker) -> signed CHP3 poses for `cohaptics run --mocap udp:...`.

Antilatency ships no Python SDK, so this bridge has two halves:

* a reader: one line per tracker state, ``STAGE X Y Z QW QX QY QZ``
  (metres, Antilatency's frame), from stdin or from ``--exec CMD``, a small
  program built on the Antilatency SDK (docs/mocap.md sketches it: it prints
  what ``ITrackingCotask::getExtrapolatedState`` returns). STAGE is the
  tracking stability stage; only ``Tracking6Dof`` is an optical fix;
* a sender: every state becomes one CHP3 datagram signed with the tracker
  key (cohaptics.mocap.pose_auth.PoseSender), to the host and to every
  receiver that challenges the bridge, each echoing that receiver's newest
  challenge so it can bound the pose's true age (protocol/PROTOCOL.md, Pose
  stream). Challenges are answered with the next state, so the reader must
  run at the tracker's rate (tens of ms between states make every echo
  late: the receiver stops the robot). Any other stage (blind IMU
  extrapolation, 3-DoF, initialisation), and a line that cannot be read, is
  sent as a NaN position: the receiver's guard stops the robot; the bridge
  never repeats an old pose as new.

Antilatency reports in a left-handed, Y-up frame (Unity's). The rigid
calibration (`cohaptics calibrate`) cannot undo a reflection, so the bridge
converts to a right-handed Z-up frame first (y and z swapped) unless
``--frame native``.

    my_alt_reader | python tools/antilatency_bridge.py --key-file hand.key --host 10.0.0.5 --port 9870
    python tools/antilatency_bridge.py --key-file hand.key --port 9870 --exec ./my_alt_reader

Tested here: the sender half, with a stand-in reader, into the real
UdpPoseSource. Not tested here: anything that touches the Antilatency SDK
or hardware (there is neither on this machine).
"""

from __future__ import annotations

import argparse
import math
import shlex
import subprocess
import sys
import time
from typing import IO, Callable, Iterable, Iterator

from cohaptics.errors import CohapticsError
from cohaptics.mocap.pose_auth import PoseSender, TrackerKey

OPTICAL_STAGE = "Tracking6Dof"
LOST = (math.nan, math.nan, math.nan)
IDENTITY = (1.0, 0.0, 0.0, 0.0)


def to_right_handed(pos, quat):
    """Unity's left-handed Y-up -> right-handed Z-up: swap y and z (a
    reflection M); a rotation R becomes M R M, i.e. (w, -x, -z, -y)."""
    x, y, z = pos
    w, qx, qy, qz = quat
    return (x, z, y), (w, -qx, -qz, -qy)


def parse_state(line: str, native: bool = False):
    """(position, quaternion) of one reader line; LOST unless an optical 6-DoF fix.
    Raises ValueError for a line that is not ``STAGE X Y Z QW QX QY QZ``."""
    fields = line.split()
    if len(fields) != 8:
        raise ValueError("expected STAGE X Y Z QW QX QY QZ, got %d fields" % len(fields))
    values = [float(v) for v in fields[1:]]
    if fields[0] != OPTICAL_STAGE or not all(math.isfinite(v) for v in values):
        return LOST, IDENTITY
    pos, quat = tuple(values[:3]), tuple(values[3:])
    return (pos, quat) if native else to_right_handed(pos, quat)


class Bridge:
    """Reader lines -> signed datagrams through ``sender`` (a PoseSender)."""

    def __init__(self, sender: PoseSender, *, native: bool = False, tracker_id: int = 0,
                 clock: Callable[[], float] = time.monotonic, log: IO[str] = sys.stderr) -> None:
        self.sender, self.native, self.tracker_id = sender, native, tracker_id
        self.clock, self.log = clock, log
        self.sent = self.lost = self.bad = 0

    def send_line(self, line: str) -> None:
        try:
            pos, quat = parse_state(line, self.native)
        except ValueError as e:
            self.bad += 1
            print("antilatency_bridge: unreadable state (%s): sending tracker-lost" % e, file=self.log)
            pos, quat = LOST, IDENTITY
        self.lost += pos is LOST
        self.sender.send(self.clock(), pos, quat, self.tracker_id)
        self.sent += 1

    def run(self, lines: Iterable[str]) -> None:
        for line in lines:
            if line.strip():
                self.send_line(line)

    def close(self) -> None:
        self.sender.close()


def _lines(args) -> Iterator[str]:
    if not args.exec:
        yield from sys.stdin
        return
    with subprocess.Popen(shlex.split(args.exec), stdout=subprocess.PIPE, text=True, bufsize=1) as proc:
        yield from proc.stdout


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--key-file", required=True, metavar="FILE",
                   help="tracker key file from 'cohaptics keys tracker new NAME --out FILE'")
    p.add_argument("--host", default="127.0.0.1", help="the cohaptics host (default %(default)s)")
    p.add_argument("--port", type=int, default=9870, help="its --mocap udp: port (default %(default)s)")
    p.add_argument("--exec", metavar="CMD", help="run this SDK reader and read its stdout (default: stdin)")
    p.add_argument("--frame", choices=("unity", "native"), default="unity",
                   help="unity: convert Antilatency's left-handed Y-up frame (default); native: send as read")
    p.add_argument("--tracker-id", type=int, default=0, help="tracker id in every packet (0..255)")
    args = p.parse_args(argv)
    try:
        sender = PoseSender(TrackerKey.load(args.key_file), [(args.host, args.port)])
    except CohapticsError as e:
        print("antilatency_bridge: error: %s" % e, file=sys.stderr)
        return 2
    bridge = Bridge(sender, native=args.frame == "native", tracker_id=args.tracker_id)
    code = 0
    try:
        bridge.run(_lines(args))
    except KeyboardInterrupt:  # Ctrl-C: the summary, then 130
        code = 130
    except OSError as e:  # --exec CMD missing or not executable, or the network is unreachable
        print("antilatency_bridge: error: %s; check --exec and --host" % e, file=sys.stderr)
        return 2
    finally:
        bridge.close()
    print("antilatency_bridge: %d poses sent, %d tracker-lost, %d unreadable" % (bridge.sent, bridge.lost, bridge.bad),
          file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
