"""OptiTrack Motive over NatNet unicast, through the PyPI ``natnet`` client.

``natnet:HOST[:PORT]?bodies=wrist,elbow[&max_gap=N]``: PORT is Motive's
command port (1510). Unicast only: the client binds its sockets to the
local address that reaches HOST (127.0.0.1 for a loopback server) and never
joins the multicast group. Rigid bodies are selected by their Motive names,
which the model definitions (NAT_MODELDEF) map to streaming ids; a body the
server flags untracked (rigid-body params bit 0 clear), sends as NaN, or
stops listing, is lost (see :mod:`cohaptics.mocap.bodies`). Each frame's
own timestamp (the suffix's seconds) shows a delay that grows mid-session
(bodies.py, "growing delay").

The worker thread polls the client with ``update_sync`` (which also sends
the unicast keep-alives) and reconnects when no frame has arrived for
``silence_s``: after a Motive restart the stream comes back as a restart
fault, never as the continuation of the old one.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from typing import Any, Sequence

from cohaptics.extras import require

from ._errors import PoseSourceError
from .bodies import BodyFrame, BodySource, Clock, host_port, parse_spec, quat_xyzw_to_wxyz

__all__ = ["NatNetSource", "open_natnet", "USAGE"]

EXTRA = "mocap-natnet"
USAGE = "natnet:HOST[:PORT]?bodies=NAME[,NAME...][&max_gap=N]"
COMMAND_PORT = 1510


def _local_address(host: str) -> str:
    """The local address the kernel would use to reach ``host`` (no packet is sent)."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect((host, COMMAND_PORT))
            return s.getsockname()[0]
    except OSError as e:
        raise PoseSourceError("natnet: cannot reach %r from this host (%s); check the address" % (host, e)) from None


def _client_class() -> type:
    from natnet import NatNetClient

    class UnicastClient(NatNetClient):
        """natnet's client with both sockets on the local unicast address: the
        stock one binds its idle unicast data socket to every interface."""

        sockets: list

        def _NatNetClient__create_data_socket(self, port: int) -> socket.socket:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            s.bind((self.local_ip_address, 0))
            s.settimeout(0.0)
            self.sockets = [s]
            return s

        def _NatNetClient__create_command_socket(self) -> socket.socket:
            s = NatNetClient._NatNetClient__create_command_socket(self)  # type: ignore[attr-defined]
            self.sockets.append(s)
            return s

    return UnicastClient


class NatNetSource(BodySource):
    """Follows ``bodies`` on the NatNet server at ``host:port`` (unicast)."""

    def __init__(self, host: str, bodies: Sequence[str], *, port: int = COMMAND_PORT, clock: Clock = time.monotonic,
                 max_frame_gap: int = 1, connect_timeout: float = 1.0, silence_s: float = 0.25) -> None:
        require("natnet", EXTRA, "the natnet: mocap source")
        super().__init__("natnet", bodies, clock=clock, max_frame_gap=max_frame_gap)
        self.host, self.port = host, port
        self._local = _local_address(host)
        self._timeout = connect_timeout
        self._silence = silence_s
        self._ids: dict[int, str] = {}  # streaming id -> body name, from the model definitions
        self._last_frame = 0.0
        self._asked = 0.0  # when the model definitions were last requested
        self._thread = threading.Thread(target=self._run, name="natnet-source", daemon=True)
        self._thread.start()

    def _on_models(self, desc: Any) -> None:
        self._ids = {rb.id_num: rb.name for rb in desc.rigid_bodies}

    def _on_frame(self, frame: Any) -> None:
        self._last_frame = time.monotonic()
        if frame.suffix.tracked_models_changed or any(rb.id_num not in self._ids for rb in frame.rigid_bodies):
            # The model list changed: ids may now mean other bodies. Nothing is
            # paired with a name until the new definitions have arrived.
            self._ids = {}
            if self._last_frame - self._asked > 0.1:
                self._asked = self._last_frame
                self._client.request_modeldef()
        poses = {}
        for rb in frame.rigid_bodies:
            name = self._ids.get(rb.id_num)
            if name is not None and rb.tracking_valid is not False:
                poses[name] = (rb.pos, quat_xyzw_to_wxyz(rb.rot))
        self.deposit(BodyFrame(frame.prefix.frame_number, poses, frame.suffix.timestamp))  # Motive's seconds

    def _connect(self) -> Any:
        client = _client_class()(server_ip_address=self.host, local_ip_address=self._local,
                                 command_port=self.port, use_multicast=False)
        client.sockets = []
        self._client = client  # the frame handler asks it for model definitions
        client.on_data_description_received_event.handlers.append(self._on_models)
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        try:
            client.connect(timeout=self._timeout)
        except BaseException:
            for s in client.sockets:  # connect() leaks them when an ICMP error ends the wait
                s.close()
            raise
        return client

    def _pump(self, client: Any) -> None:
        """Poll until the stream falls silent or close() is called."""
        self._last_frame = time.monotonic()
        while not self.stopping and time.monotonic() - self._last_frame < self._silence:
            select.select(client.sockets, [], [], 0.02)
            try:
                client.update_sync()
            except OSError as e:  # e.g. ICMP port unreachable: the server has gone
                self.stats.last_error = str(e)
                return
            except Exception as e:  # the client raises whatever its decoder hit: a packet it cannot read
                self.report("malformed", "malformed: NatNet packet the client could not decode (%s: %s)"
                            % (type(e).__name__, e))

    def _run(self) -> None:
        while not self.stopping:
            try:
                client = self._connect()
            except (TimeoutError, OSError) as e:
                self.report("disconnected", "disconnected: NatNet server %s:%d does not answer (%s)"
                            % (self.host, self.port, type(e).__name__))
                self._stop.wait(0.1)
                continue
            self._ids = {}
            self.session_started()
            try:
                client.request_modeldef()
                self._pump(client)
            finally:
                client.shutdown()
            if not self.stopping:
                self.report("disconnected", "disconnected: no NatNet frame for %.2f s; reconnecting" % self._silence)

    def close(self) -> None:
        super().close()
        self._thread.join(timeout=2.0)


def open_natnet(spec: str, *, clock: Clock = time.monotonic) -> NatNetSource:
    address, opts = parse_spec(spec, "natnet", USAGE)
    host, port = host_port(address, COMMAND_PORT, spec, USAGE)
    return NatNetSource(host, opts["bodies"], port=port, clock=clock, max_frame_gap=opts["max_gap"])
