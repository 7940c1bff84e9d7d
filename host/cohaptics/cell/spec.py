"""Nodes from a JSON spec, and ``python -m cohaptics.cell.spec SPEC`` to run one as a process.

A spec is one JSON object (or ``@FILE``); keys common to all kinds::

    {"kind": "router" | "tracker" | "robot" | "haptics" | "device",
     "cell": "cell", "bus": {"listen": [...], "connect": [...], "mode": "client"},
     "roster": {"workers": ["w1", ...], "robots": ["r1", ...], "points": 1,
                "trackers": {"tracker": ["w1", ...]}, "hosts": {"w1": ["w1"], ...}},
     "rate_hz": 100, "create_keys": false}

and per kind: tracker ``"hands": {"w1": {"source": "sim:walk", "center": [x,y,z],
"calibration": FILE, "tracker_key": NAME}}``; robot ``"name", "robot": "sim" |
"ur:HOST", "goals": [[x,y,z], ...], "haptics_lost", "slow_fraction", "near_m",
"max_age"``; haptics ``"worker"`` (or ``"workers"`` and ``"host"``: one host
rendering several workers, as the roster's ``"hosts": {"h1": ["w1", "w2"]}``
says), ``"device": "emu:"`` (or worker -> device); device ``"worker",
"device", "device_id": HEX`` (its key from the key store). Bus keys come from
the key store (``create_keys``: make missing ones, for a simulated cell).
The process runs until SIGTERM or SIGINT, then stops its robot and leaves.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from typing import Any, Dict, List, Mapping, Optional

from cohaptics.errors import CohapticsError
from cohaptics.timing import RATE_HZ

from .bus import BusConfig, BusError, Keys
from .config import CellKeys, HapticsNodeConfig, RobotNodeConfig, Roster
from .node import Router

__all__ = ["build", "load_spec", "main"]

_ROBOT_KEYS = ("haptics_lost", "slow_fraction", "near_m", "max_age", "health_max_age", "rate_hz", "max_rtt")


def load_spec(text: str) -> Dict[str, Any]:
    """A spec from JSON text or ``@FILE``."""
    try:
        if text.startswith("@"):
            with open(text[1:], encoding="utf-8") as f:
                text = f.read()
        spec = json.loads(text)
    except (OSError, ValueError) as e:
        raise BusError("cannot read the node spec: %s" % e) from None
    if not isinstance(spec, dict):
        raise BusError("a node spec is a JSON object")
    return spec


def _bus(spec: Mapping[str, Any]) -> BusConfig:
    b = dict(spec.get("bus") or {})
    return BusConfig(tuple(b.get("listen", ())), tuple(b.get("connect", ())), b.get("mode", "client"),
                     bool(b.get("allow_remote", False)))


def _trackers(spec: Mapping[str, Any], clock: Any) -> Dict[str, Any]:
    """The spec's hands; every source reads ``clock``, the node's ControllerClock."""
    from cohaptics.device.keystore import KeyStore
    from cohaptics.mocap import open_tracker
    from cohaptics.mocap.pose_auth import TrackerKey

    out = {}
    for w, h in dict(spec.get("hands") or {}).items():
        h = {"source": h} if isinstance(h, str) else dict(h)
        # A UDP bridge's own key (cohaptics keys tracker new NAME), not a bus key.
        tk: Optional[TrackerKey] = TrackerKey(*KeyStore().tracker(h["tracker_key"])) if h.get("tracker_key") else None
        out[w] = open_tracker(h.get("source", "sim:walk"), h.get("calibration"), h.get("center"), tracker_key=tk,
                              clock=clock)
    return out


def build(spec: Mapping[str, Any]) -> Any:
    """The node (or Router) a spec describes, not yet started."""
    kind = spec.get("kind")
    bus = _bus(spec)
    if kind == "router":
        return Router(bus)
    keys = Keys(spec.get("cell", "cell"))
    r = dict(spec.get("roster") or {})
    roster = Roster(tuple(r.get("workers", ())), tuple(r.get("robots", ())), int(r.get("points", 1)),
                    r.get("trackers"), r.get("hosts"))
    ck = CellKeys.from_store(roster, create=bool(spec.get("create_keys")))
    rate = float(spec.get("rate_hz", RATE_HZ))
    if kind == "tracker":
        from cohaptics.cycle import ControllerClock
        from .tracker import TrackerNode

        clock = ControllerClock()  # one clock for the step and the sources (tracker.py)
        return TrackerNode(bus, keys, _trackers(spec, clock), ck.tracker, robots=roster.robots,
                           name=spec.get("name", "tracker"), rate_hz=rate, clock=clock)
    if kind == "robot":
        return _robot(spec, bus, keys, roster, ck)
    if kind == "haptics":
        from .haptics import HapticsNode

        cfg = HapticsNodeConfig(spec.get("workers") or spec["worker"], roster, rate_hz=rate, host=spec.get("host"))
        return HapticsNode(bus, keys, cfg, spec.get("device", "emu:"), ck.robot, ck.haptics[cfg.host])
    if kind == "device":
        from cohaptics.device import BlockingDevice
        from .device_service import DeviceService, device_key

        key = device_key(bytes.fromhex(spec["device_id"]))
        return DeviceService(bus, keys, spec["worker"], BlockingDevice(spec.get("device", "emu:")), key)
    raise BusError("node kind %r: use router, tracker, robot, haptics or device" % (kind,))


def _robot(spec: Mapping[str, Any], bus: BusConfig, keys: Keys, roster: Roster, ck: CellKeys) -> Any:
    from cohaptics.cycle import GoalCycler
    from cohaptics.robot import open_robot
    from .robot import RobotNode

    cfg = RobotNodeConfig(spec["name"], roster, **{k: spec[k] for k in _ROBOT_KEYS if k in spec})
    goals = GoalCycler(spec["goals"]) if spec.get("goals") else None
    return RobotNode(bus, keys, cfg, open_robot(spec.get("robot", "sim")), ck, goals=goals)


def main(argv: Optional[List[str]] = None) -> int:
    """Run one node from a spec until SIGTERM/SIGINT; 2 on a bad spec (one line)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m cohaptics.cell.spec SPEC_JSON|@FILE", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        node = build(load_spec(args[0]))
        node.run(stop=stop)
    except (CohapticsError, KeyError, ValueError) as e:
        print("cohaptics node: %s" % (e if not isinstance(e, KeyError) else "the spec needs %s" % e),
              file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
