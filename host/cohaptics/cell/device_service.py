"""Device service: a worker's RecyGlide on the bus, for programs in any
language with Zenoh bindings (Unity/C#, JavaScript, Python).

A queryable on ``device/<worker>/cmd``. A request's payload is a CHB2
COMMAND frame with a JSON body (:mod:`cohaptics.cell.bus`) sealed with **the device's own
secret**: the key that ``cohaptics flash`` provisioned and the key store
holds for this device id, the key its link authenticates sessions with. So a
bus client is authorised exactly when it could have opened an authenticated
session with the device itself; the service adds no new grant. Commands::

    {"op": "play", "pattern": name|slot, "scale": 1..100, "loops": n|null}
    {"op": "setpoint", "position_mm": f, "depth_mm": f, "vib": name|slot|"off"}
    {"op": "stop"}
    {"op": "status"}

Each is validated by the SDK exactly as on the link. The reply is a CHB2
REPLY sealed with the same key: ``{"re": request counter, "ok": true,
"status": {state, position_mm, depth_mm, slot, flags, battery, uptime_ms}}`` or ``{"re": .., "ok": false, "error": "one line"}``. A
request that fails authentication or replays a counter is answered with an
unsealed one-line error and changes nothing. A device that a haptics node
renders safety cues on is not served here: the cue owns that device.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Dict, Optional

from cohaptics.errors import CohapticsError
from cohaptics.mocap.pose_auth import TrackerKey

from .bus import KIND_COMMAND, KIND_REPLY, BusConfig, BusError, CounterCheck, Keys, Sealer, open_json, seal_json
from .node import Node

__all__ = ["DeviceService", "DeviceClient", "device_key"]

_OPS = ("play", "setpoint", "stop", "status")
_STATUS_FIELDS = ("state", "position_mm", "depth_mm", "slot", "flags", "battery", "uptime_ms")


def device_key(device_id: bytes, *, store: Any = None) -> TrackerKey:
    """The device's own secret from the key store, as a bus key."""
    from cohaptics.device.keystore import KeyStore

    secret = (store if store is not None else KeyStore()).get(device_id)
    if secret is None:
        raise BusError("no key for device %s in the key store: provision it with 'cohaptics flash'"
                       % bytes(device_id).hex())
    return TrackerKey(bytes(device_id), secret, "device." + bytes(device_id).hex())


class DeviceService(Node):
    """Serves ``device`` (a :class:`cohaptics.device.BlockingDevice`) to bus clients
    holding ``key`` (see :func:`device_key`); ``step()`` is a no-op."""

    kind = "device"

    def __init__(self, bus: BusConfig, keys: Keys, worker: str, device: Any, key: TrackerKey, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(bus, keys, worker, clock=clock)
        keys.device(worker)
        self.device, self.key = device, key
        self._counters = CounterCheck(max_skew=2.0)  # no echo on a query: the counter bounds replay
        self._sealer = Sealer(key)
        self.served = 0
        self.refused = 0

    def _declare(self, session: Any) -> None:
        self._keep(session.declare_queryable(self.keys.device(self.name), self._on_query))

    def _on_query(self, query: Any) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            ctr, body = open_json(raw, self.key, KIND_COMMAND, self.keys.device(self.name))
            self._counters.check(ctr)
        except BusError as e:
            self.refused += 1
            query.reply(query.key_expr, ("refused: %s: %s" % (e.code, e)).encode("utf-8"))
            return
        reply = seal_json(self._sealer, KIND_REPLY, self.keys.device(self.name), {"re": ctr, **self.handle(body)})
        query.reply(query.key_expr, reply)

    def handle(self, cmd: Dict[str, Any]) -> Dict[str, Any]:
        """Carry out one authenticated command: ``{"ok": ...}`` (module docstring)."""
        op = cmd.get("op")
        if op not in _OPS:
            return {"ok": False, "error": "unknown op %r: use %s" % (op, ", ".join(_OPS))}
        try:
            if op == "play":
                self.device.play(cmd.get("pattern"), int(cmd.get("scale", 100)), cmd.get("loops"))
            elif op == "setpoint":
                self.device.send_setpoint(float(cmd["position_mm"]), float(cmd.get("depth_mm", 0.0)),
                                          cmd.get("vib", "keep"))
            elif op == "stop":
                self.device.stop()
            st = self.device.get_status()
        except KeyError as e:
            return {"ok": False, "error": "%s needs %s" % (op, e)}
        except (CohapticsError, ValueError, TypeError) as e:
            return {"ok": False, "error": str(e).splitlines()[0] if str(e) else type(e).__name__}
        self.served += 1
        return {"ok": True, "status": {f: getattr(st, f) for f in _STATUS_FIELDS}}

    def step(self) -> None:
        self.steps += 1


class DeviceClient:
    """A Python client of the service (the reference for other languages)."""

    def __init__(self, session: Any, keys: Keys, worker: str, key: TrackerKey, timeout: float = 2.0) -> None:
        self.session, self.key_expr, self.timeout = session, keys.device(worker), timeout
        self.key = key
        self._sealer = Sealer(key)

    def request(self, cmd: Dict[str, Any]) -> Dict[str, Any]:
        """Send one command; the verified reply body (BusError if none or refused)."""
        msg = seal_json(self._sealer, KIND_COMMAND, self.key_expr, cmd)
        sent = self._sealer.counter
        for reply in self.session.get(self.key_expr, payload=msg, timeout=self.timeout):
            if reply.ok is None:
                continue
            raw = reply.ok.payload.to_bytes()
            try:
                _ctr, body = open_json(raw, self.key, KIND_REPLY, self.key_expr)
            except BusError:
                raise BusError("device service: %s" % raw[:200].decode("utf-8", "replace")) from None
            if body.get("re") == sent:
                return body
        raise BusError("no reply from the device service on %s within %.1f s" % (self.key_expr, self.timeout))

    def play(self, pattern: Any, scale: int = 100, loops: Optional[int] = None) -> Dict[str, Any]:
        return self.request({"op": "play", "pattern": pattern, "scale": scale, "loops": loops})

    def setpoint(self, position_mm: float, depth_mm: float = 0.0, vib: Any = "keep") -> Dict[str, Any]:
        return self.request({"op": "setpoint", "position_mm": position_mm, "depth_mm": depth_mm, "vib": vib})
