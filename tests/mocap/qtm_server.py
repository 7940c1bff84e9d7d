"""A loopback Qualisys Track Manager real-time (QTM RT) server, protocol 1.x.

Written from the public QTM RT protocol documentation. Every packet, both
ways, is ``i32 size (header included), i32 type, body``, little-endian on
the little-endian port (the one clients use: base port + 1). Types: 0 error,
1 command, 2 XML, 3 data, 4 no more data, 6 event. Commands and replies are
NUL-terminated strings:

  on connect          -> command "QTM RT Interface connected"
  Version 1.N         -> "Version set to 1.N"
  QTMVersion          -> "QTM Version is ..."
  ByteOrder           -> "Byte order is little endian"
  GetState            -> an event packet (one byte: the state)
  GetParameters 6D    -> XML <QTM_Parameters_Ver_1.N><The_6D>...: the
                         rigid bodies' names in streaming order (before 1.21
                         with a <Bodies> count, from 1.21 one <Body> each)
  StreamFrames RATE [UDP[:ADDR]:PORT] COMPONENTS -> data packets until
                         "StreamFrames Stop" (over TCP, or over UDP to the
                         client's address and PORT)

A data packet: i64 timestamp (us), i32 frame number, i32 component count,
then components ``i32 size, i32 type, data``. 6D (type 5): i32 body count,
u16 2D drop rate, u16 out-of-sync rate, per body 3 f32 position (mm) and 9
f32 rotation matrix (column-major). 6D Euler (type 6): the same header, per
body 3 f32 position (mm) and 3 f32 angles (degrees). An untracked body is
NaN. Binds 127.0.0.1 only.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

HEADER = struct.Struct("<ii")
ERROR, COMMAND, XML, DATA, NO_MORE_DATA, EVENT = 0, 1, 2, 3, 4, 6
C_3D_NO_LABELS, C_6D, C_6D_EULER = 2, 5, 6
COMPONENTS = {"3dnolabels": C_3D_NO_LABELS, "6d": C_6D, "6deuler": C_6D_EULER}
NAN = float("nan")


def packet(ptype: int, body: bytes) -> bytes:
    return HEADER.pack(HEADER.size + len(body), ptype) + body


def text(ptype: int, s: str) -> bytes:
    return packet(ptype, s.encode() + b"\0")


def params_6d(names, minor: int) -> str:
    ver = "1.%d" % minor
    if minor >= 21:
        bodies = "".join(
            "<Body><Name>%s</Name><Enabled>true</Enabled><Color R=\"255\" G=\"0\" B=\"0\"/>"
            "<MaximumResidual>10</MaximumResidual><MinimumMarkersInBody>3</MinimumMarkersInBody>"
            "<BoneLengthTolerance>5</BoneLengthTolerance><Filter Preset=\"No filter\"/><Points/>"
            "<Data_origin>0</Data_origin><Data_orientation>0</Data_orientation></Body>" % n for n in names)
    else:
        bodies = "<Bodies>%d</Bodies>" % len(names) + "".join(
            "<Body><Name>%s</Name><RGBColor>255</RGBColor></Body>" % n for n in names)
    euler = "<Euler><First>X</First><Second>Y</Second><Third>Z</Third></Euler>"
    return "<QTM_Parameters_Ver_%s><The_6D>%s%s</The_6D></QTM_Parameters_Ver_%s>" % (ver, bodies, euler, ver)


def component(ctype: int, bodies) -> bytes:
    """One component; 3D no-labels carries no markers (this server tracks bodies only)."""
    rows = []
    for b in bodies if ctype != C_3D_NO_LABELS else ():
        pos = tuple(v * 1000.0 for v in b["pos"]) if b["tracked"] else (NAN,) * 3
        if ctype == C_6D:
            rot = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0) if b["tracked"] else (NAN,) * 9
            rows.append(struct.pack("<12f", *pos, *rot))
        else:
            rows.append(struct.pack("<6f", *pos, *((0.0,) * 3 if b["tracked"] else (NAN,) * 3)))
    body = struct.pack("<ihh", len(rows), 0, 0) + b"".join(rows)
    return HEADER.pack(HEADER.size + len(body), ctype) + body


def data_packet(number: int, t_us: int, bodies, components) -> bytes:
    comps = b"".join(component(c, bodies) for c in components)
    return packet(DATA, struct.pack("<qii", t_us, number, len(components)) + comps)


class _Client:
    def __init__(self, conn: socket.socket, addr) -> None:
        self.conn, self.addr = conn, addr
        self.minor = 25
        self.components: list | None = None
        self.udp: tuple | None = None
        self.buf = b""


class QtmServer:
    """Streams ``bodies`` (name -> position in metres) at ``rate_hz``."""

    def __init__(self, bodies: dict | None = None, *, rate_hz: float = 100.0, port: int = 0) -> None:
        self.rate_hz = rate_hz
        self.bodies = {n: {"pos": tuple(p), "tracked": True} for n, p in (bodies or {"wrist": (0.6, 0, 0.2)}).items()}
        self.frame = 0
        self.drop = 0
        self.hold = 0.0  # seconds each frame waits before it leaves (a relay on the path)
        self._held: list = []  # (due, client, packet), in order
        self.commands: list[str] = []
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", port))
        self.listener.listen(4)
        self.listener.settimeout(0.0)
        self.port = self.listener.getsockname()[1]  # the little-endian port; base port = port - 1
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self._thread = threading.Thread(target=self._run, daemon=True, name="qtm-server")
        self._thread.start()

    def set_body(self, name: str, pos, *, tracked: bool = True) -> None:
        with self._lock:
            self.bodies[name] = {"pos": tuple(pos), "tracked": tracked}

    def remove_body(self, name: str) -> None:
        with self._lock:
            del self.bodies[name]

    def send_raw(self, data: bytes) -> None:
        """Send ``data`` as is to every client, on its stream (TCP or UDP)."""
        with self._lock:
            for c in self._clients:
                if c.udp is not None:
                    self.udp.sendto(data, c.udp)
                else:
                    c.conn.sendall(data)

    @property
    def streaming(self) -> int:
        return sum(c.components is not None for c in self._clients)

    def _reply(self, c: _Client, cmd: str) -> None:
        self.commands.append(cmd)
        words = cmd.split()
        verb = words[0].lower() if words else ""
        if verb == "version" and len(words) == 2 and words[1].startswith("1."):
            c.minor = int(words[1][2:])
            c.conn.sendall(text(COMMAND, "Version set to %s" % words[1]))
        elif verb == "qtmversion":
            c.conn.sendall(text(COMMAND, "QTM Version is 2024.2 (CoHaptics loopback)"))
        elif verb == "byteorder":
            c.conn.sendall(text(COMMAND, "Byte order is little endian"))
        elif verb == "getstate":
            c.conn.sendall(packet(EVENT, bytes((3,))))  # capture started: QTM is measuring
        elif verb == "getparameters" and [w.lower() for w in words[1:]] == ["6d"]:
            c.conn.sendall(text(XML, params_6d(list(self.bodies), c.minor)))
        elif verb == "streamframes" and len(words) >= 2 and words[1].lower() == "stop":
            c.components = None
        elif verb == "streamframes" and len(words) >= 3:
            self._start_stream(c, words[2:])
        else:
            c.conn.sendall(text(ERROR, "Parse error"))

    def _start_stream(self, c: _Client, args) -> None:
        comps = [a.lower() for a in args if not a.lower().startswith("udp")]
        for a in args:
            if a.lower().startswith("udp:"):
                c.udp = (c.addr[0], int(a.split(":")[-1]))
        if not comps or any(a not in COMPONENTS for a in comps):
            c.conn.sendall(text(ERROR, "Unsupported components %s" % " ".join(comps)))
        else:
            c.components = [COMPONENTS[a] for a in comps]

    def _serve(self, c: _Client) -> bool:
        """Read what the client sent; False when it has gone."""
        try:
            data = c.conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        if not data:
            return False
        c.buf += data
        while len(c.buf) >= HEADER.size:
            size, ptype = HEADER.unpack_from(c.buf)
            if size < HEADER.size or len(c.buf) < size:
                break
            body, c.buf = c.buf[HEADER.size:size], c.buf[size:]
            if ptype == COMMAND:
                self._reply(c, body.rstrip(b"\0").decode(errors="replace"))
        return True

    def _stream(self) -> None:
        self.frame += 1
        if self.drop:
            self.drop -= 1
            return
        bodies = list(self.bodies.values())
        now = time.monotonic()
        for c in self._clients:
            if c.components is not None:  # stamped now, sent ``hold`` s later (a relay on the path)
                self._held.append((now + self.hold, c, data_packet(self.frame, int(now * 1e6), bodies, c.components)))
        while self._held and self._held[0][0] <= now:
            _, c, pkt = self._held.pop(0)
            if c.components is None or c not in self._clients:
                continue
            try:
                if c.udp is not None:
                    self.udp.sendto(pkt, c.udp)
                else:
                    c.conn.sendall(pkt)
            except OSError:  # a client that stopped reading: QTM drops it too
                c.components = None

    def _accept(self) -> None:
        try:
            conn, addr = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        conn.setblocking(False)
        conn.sendall(text(COMMAND, "QTM RT Interface connected"))
        self._clients.append(_Client(conn, addr))

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            time.sleep(min(period / 2, 0.005))
            with self._lock:
                self._accept()
                for c in list(self._clients):
                    if not self._serve(c):
                        c.conn.close()
                        self._clients.remove(c)
                now = time.monotonic()
                if now >= next_t:
                    self._stream()
                    next_t = max(next_t + period, now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for c in self._clients:
            c.conn.close()
        self.listener.close()
        self.udp.close()

    def __enter__(self) -> "QtmServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()



def main() -> None:
    """``python qtm_server.py [PORT] NAME=X,Y,Z ...``: serve in its own process
    (libmotioncapture holds the GIL while it connects, so an in-process server
    could not answer). Prints the port, then obeys stdin lines: ``untrack
    NAME``, ``track NAME``, ``remove NAME``, ``drop N``, ``raw HEX``; EOF stops it."""
    import sys

    args = sys.argv[1:]
    port = int(args.pop(0)) if args and args[0].isdigit() else 0
    bodies = {a.split("=")[0]: tuple(float(v) for v in a.split("=")[1].split(",")) for a in args}
    with QtmServer(bodies, port=port) as srv:
        print(srv.port, flush=True)
        for line in sys.stdin:
            verb, _, arg = line.strip().partition(" ")
            if verb in ("untrack", "track"):
                srv.set_body(arg, srv.bodies[arg]["pos"], tracked=verb == "track")
            elif verb == "remove":
                srv.remove_body(arg)
            elif verb == "drop":
                srv.drop = int(arg)
            elif verb == "raw":
                srv.send_raw(bytes.fromhex(arg))
            print("ok", flush=True)


if __name__ == "__main__":
    main()
