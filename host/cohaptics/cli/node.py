"""cohaptics node KIND: one node of the cell as a process, on the Zenoh bus.

Kinds: router, tracker, robot, haptics, device-service, recorder. Every node
is a Zenoh client of the cell's router (``--connect``, loopback only unless
``--allow-remote``; scouting is always off). With ``--layout FILE`` (written
by ``cohaptics cell``) a node plays its part of the simulated cell. Without
it, it is a real node: keys from the key store, mocap sources and devices by
their usual connection strings.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from typing import Any, Dict, List

from cohaptics.errors import CohapticsError, ConfigError
from cohaptics.timing import RATE_HZ

from ._args import positive
from ._node_parts import Part, name_list, recorder_part

KINDS = ("router", "tracker", "robot", "haptics", "device-service", "recorder")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

EPILOG = """examples:
  cohaptics node router --listen tcp/127.0.0.1:7447
  cohaptics node tracker --hand w1=udp:9000 --hand w2=sim:walk
  cohaptics node robot --name r1 --workers w1,w2 --robot sim
  cohaptics node haptics --worker w1 --robots r1 --device emu:
  cohaptics node device-service --worker w1 --device emu: --device-id 0123abcd
  cohaptics node recorder --robots r1 --workers w1,w2 --out cell_log.npz
Bus keys come from the key store (cohaptics keys tracker new robot.r1 ...);
--create-keys makes missing ones (a simulated cell only).
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("node", help="run one cell node (tracker, robot, haptics...) on the Zenoh bus",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=KINDS, help="which node")
    b = p.add_argument_group("bus")
    b.add_argument("--connect", action="append", default=None, metavar="EP",
                   help="router endpoint (default %s)" % DEFAULT_ENDPOINT)
    b.add_argument("--listen", action="append", default=None, metavar="EP", help="router only: listen endpoint")
    b.add_argument("--cell-name", default="cell", help="the cell's name in every key (default: cell)")
    b.add_argument("--allow-remote", action="store_true", help="allow non-loopback endpoints (a real cell)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=RATE_HZ, help="step rate, Hz (default %g)" % RATE_HZ)
    p.add_argument("--create-keys", action="store_true", help="make missing bus keys in the key store")
    p.add_argument("--layout", default=None, metavar="FILE", help="play this part of a simulated cell (cell.json)")
    p.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)
    n = p.add_argument_group("node")
    n.add_argument("--name", default=None, help="robot: its name; tracker/recorder: the node's name")
    n.add_argument("--workers", default="", help="robot, recorder: the roster's workers, comma-separated")
    n.add_argument("--robots", default="", help="haptics, recorder: the robots, comma-separated")
    n.add_argument("--worker", default="", help="haptics, device-service: the worker (haptics: comma-separated)")
    n.add_argument("--hand", action="append", default=[], metavar="W=SOURCE",
                   help="tracker: worker W's mocap source (udp:PORT, replay:FILE, sim:walk)")
    n.add_argument("--robot", default="sim", help="robot: sim or ur:HOST (default sim)")
    n.add_argument("--haptics-lost", default="slow", choices=("slow", "stop"), help="robot: the haptics-lost policy")
    n.add_argument("--device", default="emu:", help="haptics, device-service: the RecyGlide (default emu:)")
    n.add_argument("--device-id", default=None, help="device-service: the device id (hex) in the key store")
    n.add_argument("--out", default="cell_log.npz", help="recorder: the log file (default cell_log.npz)")
    n.add_argument("--t0", type=float, default=None, help="recorder: the cell clock's zero (monotonic s)")
    p.set_defaults(func=run)


def _bus(args: argparse.Namespace) -> Any:
    from cohaptics.cell.bus import BusConfig

    if args.kind == "router":
        if not args.listen:
            raise ConfigError("the router needs --listen EP, e.g. --listen %s" % DEFAULT_ENDPOINT)
        return BusConfig(tuple(args.listen), (), "router", args.allow_remote)
    if args.listen:
        raise ConfigError("--listen is for the router; other nodes --connect to it")
    return BusConfig((), tuple(args.connect or [DEFAULT_ENDPOINT]), "client", args.allow_remote)


def _check(args: argparse.Namespace) -> None:
    """Every option check that needs no bus, before anything starts."""
    positive("--duration", args.duration)
    positive("--rate", args.rate, "Hz", maximum=1000.0)
    if args.layout:
        return
    need = {"robot": (("--name", args.name), ("--workers", args.workers)),
            "haptics": (("--worker", args.worker), ("--robots", args.robots)),
            "device-service": (("--worker", args.worker), ("--device-id", args.device_id)),
            "recorder": (("--robots", args.robots), ("--workers", args.workers)),
            "tracker": (("--hand", args.hand),)}.get(args.kind, ())
    for opt, val in need:
        if not val:
            raise ConfigError("cohaptics node %s needs %s (or --layout FILE of a simulated cell)" % (args.kind, opt))
    for h in args.hand:
        if "=" not in h or not h.partition("=")[0] or not h.partition("=")[2]:
            raise ConfigError("--hand %r: use WORKER=SOURCE, e.g. --hand w1=udp:9000" % h)
    if args.kind == "haptics" and len(name_list(args.worker, "--worker")) != 1:
        raise ConfigError("a haptics node without --layout renders one worker: --worker W")


def run(args: argparse.Namespace) -> int:
    from cohaptics.extras import CELL, require

    _check(args)
    require("zenoh", CELL, "cohaptics node")
    bus = _bus(args)
    from cohaptics.cell.launcher import Control

    control = Control(args.supervised, args.duration)
    interrupted: List[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        interrupted.append(signum)
        control.request_stop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    part = _build(args, bus)
    try:
        part.start()
        control.ready()
        control.wait_go()
        info = part.run(control, args.rate)
    finally:
        part.close()
    control.result(info)
    if not args.supervised:
        print(json.dumps(info, default=float))
    return 130 if interrupted and interrupted[0] == signal.SIGINT else 0


def _build(args: argparse.Namespace, bus: Any) -> Part:
    from cohaptics.cell.bus import Keys

    keys = Keys(args.cell_name)
    if args.kind == "router":
        from cohaptics.cell.node import Router

        return _RouterPart(Router(bus))
    if args.layout:
        from ._cell_nodes import build_layout_part

        return build_layout_part(args, bus, keys)
    return _spec_part(args, bus)


class _RouterPart(Part):
    def __init__(self, router: Any) -> None:
        super().__init__([], step=lambda dt: None)
        self.router = router

    def start(self) -> None:
        self.router.start()

    def run(self, control: Any, rate: float) -> Dict[str, Any]:
        return super().run(control, 20.0)

    def close(self) -> None:
        self.router.close()


def _spec_part(args: argparse.Namespace, bus: Any) -> Part:
    """A real node through the bus layer's spec builder (one source of the
    node kinds' wiring)."""
    from cohaptics.cell.spec import build

    spec: Dict[str, Any] = {"kind": {"device-service": "device"}.get(args.kind, args.kind), "cell": args.cell_name,
                            "bus": {"connect": list(bus.connect), "mode": "client", "allow_remote": bus.allow_remote},
                            "rate_hz": args.rate, "create_keys": args.create_keys}
    if args.kind == "recorder":
        return _recorder_part(args, bus)
    if args.kind == "tracker":
        spec["hands"] = {h.partition("=")[0]: h.partition("=")[2] for h in args.hand}
        spec["roster"] = {"workers": list(spec["hands"])}
    elif args.kind == "robot":
        spec.update(name=args.name, robot=args.robot, haptics_lost=args.haptics_lost,
                    roster={"workers": name_list(args.workers, "--workers"), "robots": [args.name]})
    elif args.kind == "haptics":
        spec.update(worker=args.worker.strip(), device=args.device,
                    roster={"workers": [args.worker.strip()], "robots": name_list(args.robots, "--robots")})
    else:
        spec.update(worker=args.worker.strip(), device=args.device, device_id=args.device_id)
        spec["roster"] = {"workers": [args.worker.strip()]}
    try:
        node = build(spec)
    except KeyError as e:
        raise ConfigError("cohaptics node %s needs %s" % (args.kind, e)) from None
    except ValueError as e:
        raise ConfigError("cohaptics node %s: %s" % (args.kind, e)) from None
    stats = getattr(node, "stats", None)
    if args.kind == "robot" and stats is not None:
        return Part([node], result=lambda: {"protective_stops": stats.protective_stops,
                                             "haptics_lost_steps": stats.haptics_lost_steps,
                                             "last_reason": stats.last_reason})
    return Part([node])


def _recorder_part(args: argparse.Namespace, bus: Any) -> Part:
    import time

    from cohaptics.cell.bus import Keys, node_key
    from cohaptics.cell.recorder import RecorderNode

    robots, workers = name_list(args.robots, "--robots"), name_list(args.workers, "--workers")
    rk = {r: node_key("robot", r, create=args.create_keys) for r in robots}
    node = RecorderNode(bus, Keys(args.cell_name), rk, workers, t0=args.t0 if args.t0 is not None else time.monotonic())
    return recorder_part(node, args.out, use_go=args.t0 is None)


if __name__ == "__main__":  # pragma: no cover
    from cohaptics.cli import main

    sys.exit(main(["node"] + sys.argv[1:]))
