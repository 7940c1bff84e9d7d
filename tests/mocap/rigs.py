"""One loopback server per vendor source, behind the same small interface, so
the contract tests (test_vendor_contract.py) run unchanged on each."""

from __future__ import annotations

import importlib
import struct

import pytest

from mocap_helpers import ServerProcess

from cohaptics.mocap import open_tracker


WRIST, ELBOW, OTHER = (0.6, 0.1, 0.2), (0.45, 0.15, 0.35), (1.5, -0.5, 0.1)
BODIES = {"other": OTHER, "wrist": WRIST, "elbow": ELBOW}  # "other" is never followed


class NatNetRig:
    """natnet: against natnet_server.NatNetServer, in this process."""

    client, server = "natnet", ("natnet_server", "NatNetServer")
    drop_frames, drop_code, malformed_code = 3, "frame_drop", "malformed"

    def __init__(self, bodies: dict) -> None:
        pytest.importorskip(self.client, reason="needs the client library's mocap-* extra")
        self._cls = getattr(importlib.import_module(self.server[0]), self.server[1])
        self.bodies = bodies
        self.srv = self._cls(bodies)
        self.port = self.srv.port

    def spec(self, names) -> str:
        return "%s:127.0.0.1:%d?bodies=%s" % (self.client.split("_")[0], self.port, ",".join(names))

    def track(self, name: str, tracked: bool = True) -> None:
        self.srv.set_body(name, self.bodies[name], tracked=tracked)  # QTM: NaN; NatNet: valid bit clear

    def drop(self, n: int) -> None:
        self.srv.drop = n

    def hold(self, seconds: float) -> None:
        """From now on every frame reaches the client ``seconds`` after it was stamped."""
        self.srv.hold = seconds

    def malformed(self) -> None:
        from natnet_server import NAT_FRAMEOFDATA, message

        self.srv.send_raw(message(NAT_FRAMEOFDATA, struct.pack("<ii", 7, 1)))  # a frame cut short

    def stop(self) -> None:
        self.srv.close()

    def start_again(self) -> None:
        self.srv = self._cls(self.bodies, port=self.port)  # the frame counter starts from 1 again

    def close(self) -> None:
        self.srv.close()


class QtmRig(NatNetRig):
    """qtm: against qtm_server.QtmServer, in this process."""

    client, server = "qtm_rt", ("qtm_server", "QtmServer")
    drop_frames = 2

    def malformed(self) -> None:
        from qtm_server import C_6D, DATA, HEADER, packet

        comp = HEADER.pack(HEADER.size + 8, C_6D) + struct.pack("<ihh", 5, 0, 0)  # 5 bodies announced, none sent
        self.srv.send_raw(packet(DATA, struct.pack("<qii", 0, 10**6, 1) + comp))


class MotionCaptureRig:
    """motioncapture:qualisys: against qtm_server.py in its own process
    (libmotioncapture holds the GIL while it connects). It gives no frame
    counter, so a gap shows as stale; a frame that breaks the C++ client ends
    the child process: disconnected."""

    drop_frames, drop_code, malformed_code = 30, "stale", "disconnected"

    def __init__(self, bodies: dict) -> None:
        pytest.importorskip("motioncapture", reason="needs the mocap-motioncapture extra")
        self.args = ["%s=%s" % (n, ",".join("%g" % v for v in p)) for n, p in bodies.items()]
        self.srv = ServerProcess(*self.args)
        self.port = self.srv.port

    def spec(self, names) -> str:
        # libmotioncapture takes QTM's base port and adds 1 for the little-endian one.
        return "motioncapture:qualisys:127.0.0.1:%d?bodies=%s" % (self.port - 1, ",".join(names))

    def track(self, name: str, tracked: bool = True) -> None:
        self.srv.send(("track " if tracked else "untrack ") + name)

    def drop(self, n: int) -> None:
        self.srv.send("drop %d" % n)

    def malformed(self) -> None:
        from qtm_server import C_6D_EULER, DATA, HEADER, packet

        comp = HEADER.pack(HEADER.size + 8, C_6D_EULER) + struct.pack("<ihh", 100000, 0, 0)
        self.srv.send("raw " + packet(DATA, struct.pack("<qii", 0, 10**6, 1) + comp).hex())

    def stop(self) -> None:
        self.srv.close()

    def start_again(self) -> None:
        self.srv = ServerProcess(*self.args, port=self.port)

    def close(self) -> None:
        self.srv.close()


RIGS = {"natnet": NatNetRig, "qtm": QtmRig, "motioncapture": MotionCaptureRig}


def rig_and_tracker(cls):
    """For a fixture: (rig with BODIES, tracker following wrist and elbow)."""
    rig = cls(BODIES)
    tracker = open_tracker(rig.spec(["wrist", "elbow"]))
    yield rig, tracker
    tracker.close()
    rig.close()


# The fixtures of the vendor-source tests, imported by them (a conftest.py
# here would shadow tests/conftest.py, which other tests import by name).
@pytest.fixture
def both(request):
    """(rig, tracker) for the module's RIG, or for the rig class a test is
    parametrised with (indirect)."""
    yield from rig_and_tracker(getattr(request, "param", None) or request.module.RIG)


@pytest.fixture
def rig(both):
    return both[0]


@pytest.fixture
def server(both):
    return both[0].srv


@pytest.fixture
def tracker(both):
    return both[1]
