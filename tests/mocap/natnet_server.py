"""A loopback NatNet 3.1 server (OptiTrack Motive's streaming side), unicast only.

Written from the public NatNet SDK documentation of the packet layouts
(NatNet "Data Types" pages, the SDK's sample packet client description):
every message is ``u16 message id, u16 payload bytes, payload``, little-endian.

  NAT_CONNECT (0)        client -> server; answered with NAT_SERVERINFO (1):
                         char[256] app name, u8[4] app version, u8[4] NatNet
                         version, then (3.0+) u64 clock frequency, u16 data
                         port, u8 multicast flag, u8[4] multicast group.
  NAT_KEEPALIVE (10)     client -> server, keeps a unicast client alive.
  NAT_REQUEST_MODELDEF (4) -> NAT_MODELDEF (5): i32 dataset count, then per
                         rigid body: i32 type 1, name, i32 id, i32 parent id,
                         3 f32 offset, i32 marker count (0).
  NAT_FRAMEOFDATA (7)    server -> client: i32 frame number, i32 marker sets
                         (0), i32 unlabeled markers (0), i32 rigid bodies and
                         per body i32 id, 3 f32 position, 4 f32 quaternion
                         (x, y, z, w), f32 mean error, i16 params (bit 0:
                         tracking valid); i32 skeletons (0), i32 labeled
                         markers (0), i32 force plates (0), i32 devices (0);
                         suffix u32 timecode, u32 subframe, f64 timestamp,
                         3 u64 camera/receive/transmit stamps, i16 params
                         (bit 1: tracked models changed), i32 end of data.

Unicast streaming goes to the address each client sent NAT_CONNECT from (its
command socket), for as long as it keeps sending keep-alives. Binds
127.0.0.1 only. Test hooks: untrack / remove a body, drop frames, send raw
bytes, restart (a new session with the frame counter from 1).
"""

from __future__ import annotations

import socket
import struct
import threading
import time

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST_MODELDEF, NAT_MODELDEF = 0, 1, 4, 5
NAT_FRAMEOFDATA, NAT_KEEPALIVE = 7, 10
VERSION = (3, 1, 0, 0)
CLIENT_TIMEOUT_S = 1.0


def message(mid: int, payload: bytes) -> bytes:
    return struct.pack("<HH", mid, len(payload)) + payload


def server_info(data_port: int) -> bytes:
    name = b"CoHaptics loopback Motive".ljust(256, b"\0")
    return message(NAT_SERVERINFO, name + bytes((3, 1, 0, 0)) + bytes(VERSION)
                   + struct.pack("<QHB4s", 10_000_000, data_port, 0, bytes((0, 0, 0, 0))))


def model_def(bodies: dict) -> bytes:
    out = [struct.pack("<i", len(bodies))]
    for name, body in bodies.items():
        out.append(struct.pack("<i", 1) + name.encode() + b"\0" + struct.pack("<ii3fi", body["id"], -1, 0, 0, 0, 0))
    return message(NAT_MODELDEF, b"".join(out))


def frame_of_data(number: int, bodies: dict, t: float, models_changed: bool = False) -> bytes:
    out = [struct.pack("<iii", number, 0, 0), struct.pack("<i", len(bodies))]
    for body in bodies.values():
        x, y, z = body["pos"]
        qw, qx, qy, qz = body["quat"]
        out.append(struct.pack("<i3f4ffh", body["id"], x, y, z, qx, qy, qz, qw, 0.0005, 1 if body["tracked"] else 0))
    out.append(struct.pack("<iiii", 0, 0, 0, 0))
    stamp = int(t * 1e7)
    out.append(struct.pack("<IIdQQQhi", 0, 0, t, stamp, stamp, stamp, 2 if models_changed else 0, 0))
    return message(NAT_FRAMEOFDATA, b"".join(out))


class NatNetServer:
    """Streams ``bodies`` at ``rate_hz`` to every connected unicast client."""

    def __init__(self, bodies: dict | None = None, *, rate_hz: float = 120.0, port: int = 0) -> None:
        self.rate_hz = rate_hz
        self.bodies: dict = {}
        for i, (name, pos) in enumerate((bodies or {"wrist": (0.6, 0.0, 0.2)}).items()):
            self.set_body(name, pos, body_id=i + 1)
        self.frame = 0
        self.drop = 0  # frames to skip (counter advances, nothing is sent)
        self.hold = 0.0  # seconds each frame waits before it leaves (a relay on the path)
        self._held: list = []  # (due, packet), in order
        self.models_changed = False
        self.connects = 0
        self._clients: dict = {}  # address -> last keep-alive time
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.5 / rate_hz)
        self.port = self.sock.getsockname()[1]
        self._thread = threading.Thread(target=self._run, daemon=True, name="natnet-server")
        self._thread.start()

    def set_body(self, name: str, pos, quat=(1.0, 0.0, 0.0, 0.0), *, tracked: bool = True,
                 body_id: int | None = None) -> None:
        old = self.bodies.get(name)
        bid = body_id if body_id is not None else (old["id"] if old else len(self.bodies) + 1)
        self.bodies[name] = {"id": bid, "pos": tuple(pos), "quat": tuple(quat), "tracked": tracked}

    def remove_body(self, name: str) -> None:
        with self._lock:
            del self.bodies[name]
            self.models_changed = True

    def send_raw(self, data: bytes) -> None:
        with self._lock:
            for addr in list(self._clients):
                self.sock.sendto(data, addr)

    @property
    def clients(self) -> int:
        return len(self._clients)

    def _handle(self, data: bytes, addr) -> None:
        if len(data) < 4:
            return
        mid = struct.unpack_from("<H", data)[0]
        if mid == NAT_CONNECT:
            self.connects += 1
            self._clients[addr] = time.monotonic()
            self.sock.sendto(server_info(self.port), addr)
        elif mid == NAT_KEEPALIVE and addr in self._clients:
            self._clients[addr] = time.monotonic()
        elif mid == NAT_REQUEST_MODELDEF:
            self.sock.sendto(model_def(self.bodies), addr)

    def _stream(self, now: float) -> None:
        self.frame += 1
        if self.drop:
            self.drop -= 1
            return
        self._held.append((now + self.hold, frame_of_data(self.frame, self.bodies, now, self.models_changed)))
        self.models_changed = False
        while self._held and self._held[0][0] <= now:
            pkt = self._held.pop(0)[1]
            for addr, seen in list(self._clients.items()):
                if now - seen > CLIENT_TIMEOUT_S:
                    del self._clients[addr]
                else:
                    self.sock.sendto(pkt, addr)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
                with self._lock:
                    self._handle(data, addr)
            except (socket.timeout, BlockingIOError, ConnectionResetError):
                pass
            now = time.monotonic()
            if now >= next_t:
                with self._lock:
                    self._stream(now)
                next_t = max(next_t + period, now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def __enter__(self) -> "NatNetServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
