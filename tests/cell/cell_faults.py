"""Fault-injection helpers: a raw publisher of signed points, a TCP proxy
that can cut a node off the bus (a partition: no FIN, bytes just stop), and
node processes (``python -m cohaptics.cell.spec``) to kill -9."""

from __future__ import annotations

import json
import select
import socket
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from cohaptics.cell.bus import KIND_POINTS, Sealer, echo_subscriber, encode_points, open_session
from cohaptics.cell.echo import EchoBook
from cohaptics.mocap.pose_auth import TrackerKey

from cell_helpers import client_bus


class RawTracker:
    """Publishes tracker ``name``'s points for ``worker`` exactly as told:
    ``position`` (NaN allowed), ``burst`` messages per step (a flood), signed
    with ``key``, echoing the robots' challenges as a tracker node does."""

    def __init__(self, port: int, keys: Any, worker: str, key: TrackerKey, position, name: str = "tracker") -> None:
        self.session = open_session(client_bus(port))
        self.key_expr = keys.points(name)
        self.pub = self.session.declare_publisher(self.key_expr)
        self.sealer = Sealer(key)
        self.echoes = EchoBook(time.monotonic)
        self._sub = echo_subscriber(self.session, keys, "robot", self.echoes, None, "tracker", name)
        self.worker = worker
        self.position = np.asarray(position, dtype=float)
        self.burst = 1

    def message(self) -> bytes:
        body = encode_points(time.monotonic(), {self.worker: self.position}, 1)
        return self.sealer.seal(KIND_POINTS, self.key_expr, body, self.echoes.take())

    def step(self) -> None:
        for _ in range(self.burst):
            self.pub.put(self.message())

    def close(self) -> None:
        self.session.close()


class Proxy:
    """Forwards 127.0.0.1:port -> 127.0.0.1:target; ``cut = True`` stops all
    forwarding (sockets stay open, as in a partition) until set back."""

    def __init__(self, target: int) -> None:
        self.target = target
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(8)
        self.port = self.listener.getsockname()[1]
        self.cut = False
        self._stop = False
        self._pairs: List[tuple] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while not self._stop:
            try:
                r, _, _ = select.select([self.listener], [], [], 0.05)
                if not r:
                    continue
                a, _ = self.listener.accept()
                b = socket.create_connection(("127.0.0.1", self.target))
            except (OSError, ValueError):  # closed under us: the proxy is shutting down
                return
            self._pairs.append((a, b))
            self._serve(a, b)

    def _serve(self, a: socket.socket, b: socket.socket) -> None:
        """Forward one accepted connection (a subclass may hold its bytes)."""
        threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, a: socket.socket, b: socket.socket) -> None:
        peer = {a: b, b: a}
        try:
            while not self._stop:
                if self.cut:
                    time.sleep(0.005)
                    continue
                r, _, _ = select.select([a, b], [], [], 0.02)
                for s in r:
                    data = s.recv(65536)
                    if not data:
                        return
                    peer[s].sendall(data)
        except OSError:
            return
        finally:
            a.close()
            b.close()

    def close(self) -> None:
        self._stop = True
        time.sleep(0.06)  # let the accept loop see the flag before its socket goes
        self.listener.close()


def spawn(spec: Dict[str, Any]) -> subprocess.Popen:
    """One node as its own process (stderr to a pipe, for the failure message)."""
    return subprocess.Popen([sys.executable, "-m", "cohaptics.cell.spec", json.dumps(spec)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def kill9(proc: subprocess.Popen) -> None:
    proc.kill()  # SIGKILL: no clean-up, no goodbye on the bus
    proc.wait(5)


def wait_for(pred: Callable[[], bool], timeout: float = 8.0, what: str = "",
             procs: Optional[List[subprocess.Popen]] = None) -> None:
    """Poll ``pred`` (a liveness wait, not a timing assertion)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return
        for p in procs or ():
            if p.poll() is not None:
                raise AssertionError("node process exited %s: %s" % (p.returncode, p.stderr.read().decode()[-2000:]))
        time.sleep(0.01)
    raise AssertionError("timed out waiting for %s" % what)


class Observer:
    """Watches the cell from its own session: verified robot states and cue reports."""

    def __init__(self, port: int, keys: Any, cell_keys: Any) -> None:
        from cohaptics.cell.bus import KIND_HEALTH, KIND_STATE, decode_health, decode_state, open_frame

        self.session = open_session(client_bus(port))
        self._lock = threading.Lock()
        self.states: Dict[str, List[dict]] = {}
        self.reports: Dict[str, dict] = {}

        def on_state(s: Any) -> None:
            r = keys.name_of(s.key_expr)
            f = open_frame(s.payload.to_bytes(), cell_keys.robot[r], KIND_STATE, keys.state(r))
            body = decode_state(f.body, r)
            with self._lock:
                self.states.setdefault(r, []).append(body)

        def on_report(s: Any) -> None:
            w = keys.name_of(s.key_expr)
            f = open_frame(s.payload.to_bytes(), cell_keys.haptics[w], KIND_HEALTH, keys.health(w))
            with self._lock:
                self.reports.update(decode_health(f.body))

        self._subs = [self.session.declare_subscriber("%s/robot/*/state" % keys.base, on_state),
                      self.session.declare_subscriber("%s/haptics/*/health" % keys.base, on_report)]

    def state(self, robot: str) -> Optional[dict]:
        with self._lock:
            s = self.states.get(robot)
            return s[-1] if s else None

    def mark(self, robot: str) -> int:
        with self._lock:
            return len(self.states.get(robot, []))

    def since(self, robot: str, mark: int) -> List[dict]:
        with self._lock:
            return list(self.states.get(robot, [])[mark:])

    def report(self, worker: str) -> Optional[dict]:
        with self._lock:
            return self.reports.get(worker)

    def close(self) -> None:
        self.session.close()
