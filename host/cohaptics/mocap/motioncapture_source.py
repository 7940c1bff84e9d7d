"""Any system libmotioncapture speaks (Vicon, Qualisys, OptiTrack, VRPN, ...),
through its Python bindings (PyPI ``motioncapture``).

``motioncapture:TYPE:HOST[:PORT]?bodies=wrist,elbow``: TYPE is
libmotioncapture's back-end name (qualisys, vicon, optitrack, vrpn, ...),
HOST its ``hostname`` option and PORT, if given, its ``port`` option (for
qualisys: QTM's base port, 22222). Tested here: the qualisys back-end
against the loopback QTM RT server in tests/mocap (see docs/mocap.md).

The bindings run in a child process (``_motioncapture_child.py``): they hold
the GIL while connecting, block without a timeout while waiting for a frame,
and parse network input in C++. A child that stops sending frames for
``silence_s`` is killed and started again; its exit, hang or crash is a
disconnected tracker, and the new session a restart. libmotioncapture gives
no frame counter and no frame timestamp through these bindings, so frame
drops show only as age since arrival (the guard's stale check) and a delay
added on the path is not seen at all (docs/mocap.md); it leaves untracked
bodies out of the frame, which makes them lost.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

from cohaptics.extras import require

from ._errors import PoseSourceError
from .bodies import BodyFrame, BodySource, Clock, parse_spec

__all__ = ["MotionCaptureSource", "open_motioncapture", "USAGE"]

EXTRA = "mocap-motioncapture"
USAGE = "motioncapture:TYPE:HOST[:PORT]?bodies=NAME[,NAME...]"
_CHILD = str(Path(__file__).with_name("_motioncapture_child.py"))
# libmotioncapture 1.1's back-ends (MotionCapture::connect); only qualisys is tested here.
BACKENDS = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "nokov", "vrpn", "motionanalysis",
            "fzmotion")


class MotionCaptureSource(BodySource):
    """Follows ``bodies`` through ``motioncapture.connect(kind, config)``."""

    def __init__(self, kind: str, config: dict, bodies: Sequence[str], *, clock: Clock = time.monotonic,
                 connect_timeout: float = 3.0, silence_s: float = 0.25) -> None:
        require("motioncapture", EXTRA, "the motioncapture: mocap source")
        super().__init__("motioncapture:" + kind, bodies, clock=clock)
        self._args = [sys.executable, _CHILD, kind, json.dumps(config)]
        self._timeout = connect_timeout
        self._silence = silence_s
        self._child: subprocess.Popen | None = None
        self._last = 0.0
        self._session_frames = 0
        self._reader: threading.Thread | None = None
        self._thread = threading.Thread(target=self._run, name="motioncapture-source", daemon=True)
        self._thread.start()

    def _read_lines(self, child: subprocess.Popen) -> None:
        """Reader thread: "C" = connected, "F {json}" = a frame; other lines
        are the C++ library's own messages."""
        for line in child.stdout:
            if line.startswith("C"):
                self._last = time.monotonic()
                self.session_started()
            elif line.startswith("F "):
                self._last = time.monotonic()
                self._session_frames += 1
                self._frame(line[2:])
            else:
                self.stats.last_error = line.strip()

    def _frame(self, text: str) -> None:
        try:
            raw = json.loads(text)
            poses = {n: (v[0:3], v[3:7]) for n, v in raw.items()
                     if len(v) == 7 and all(isinstance(x, float) and math.isfinite(x) for x in v)}
        except (ValueError, TypeError, AttributeError) as e:
            self.report("malformed", "malformed: libmotioncapture frame unreadable (%s)" % e)
            return
        self.deposit(BodyFrame(None, poses))

    def _spawn(self) -> subprocess.Popen:
        child = subprocess.Popen(self._args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, bufsize=1)
        self._child = child
        self._last = time.monotonic()
        self._session_frames = 0
        self._reader = threading.Thread(target=self._read_lines, args=(child,), daemon=True)
        self._reader.start()
        return child

    def _watch(self, child: subprocess.Popen) -> str:
        """Wait until the child exits or falls silent; why it ended."""
        limit = self._timeout
        while not self.stopping:
            if child.poll() is not None:
                err = (child.stderr.read() or "").strip().splitlines()
                return "libmotioncapture exited (%s)" % (err[-1] if err else "code %s" % child.returncode)
            if time.monotonic() - self._last > limit:
                return "no frame for %.2f s" % limit
            if self._session_frames:  # the first frame may take a while after connecting
                limit = self._silence
            self._stop.wait(0.01)
        return "closed"

    def _end(self, child: subprocess.Popen) -> None:
        if child.poll() is None:
            child.kill()
        child.wait()
        for f in (child.stdin, child.stdout, child.stderr):
            f.close()
        if self._reader is not None:
            self._reader.join(timeout=1.0)

    def _run(self) -> None:
        while not self.stopping:
            child = self._spawn()
            why = self._watch(child)
            self._end(child)
            if not self.stopping:
                self.report("disconnected", "disconnected: %s; reconnecting" % why)
                self._stop.wait(0.2)

    def close(self) -> None:
        super().close()
        self._thread.join(timeout=3.0)


def open_motioncapture(spec: str, *, clock: Clock = time.monotonic) -> MotionCaptureSource:
    address, opts = parse_spec(spec, "motioncapture", USAGE)
    kind, _, hostport = address.partition(":")
    if not kind or not hostport:
        raise PoseSourceError("bad mocap source %r: need a back-end and a host; use %s" % (spec, USAGE))
    if kind.lower() not in BACKENDS:
        raise PoseSourceError("bad mocap source %r: unknown libmotioncapture back-end %r; use one of %s"
                              % (spec, kind, ", ".join(BACKENDS)))
    host, sep, port = hostport.rpartition(":")
    config = {"hostname": host if sep else hostport, "enable_pointcloud": "0"}
    if sep:
        if not port.isdigit():
            raise PoseSourceError("bad mocap source %r: port must be a number; use %s" % (spec, USAGE))
        config["port"] = port
    if opts["max_gap"] != 1:
        raise PoseSourceError("bad mocap source %r: libmotioncapture gives no frame counter, so max_gap "
                              "does not apply" % spec)
    return MotionCaptureSource(kind.lower(), config, opts["bodies"], clock=clock)
