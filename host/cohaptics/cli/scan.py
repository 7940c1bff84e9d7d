"""``cohaptics scan``: list BLE devices advertising the RecyGlide service."""

from __future__ import annotations

import argparse
import asyncio
import json

import cohaptics_protocol as P

from cohaptics.errors import DeviceNotFoundError
from ._args import positive

EPILOG = """examples:
  cohaptics scan                      # 5 s scan, strongest signal first
  cohaptics scan --timeout 10
  cohaptics scan --name RecyGlide-2   # only this advertised name
  cohaptics scan --json

Then connect with the address shown, e.g.
  cohaptics info -d ble:AA:BB:CC:DD:EE:FF

Only devices whose advertisement lists the service %s are shown.
""" % P.SERVICE_UUID


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("scan", help="find RecyGlides advertising over BLE",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds to scan (default: %(default)s)")
    p.add_argument("--name", help="only devices advertising this local name")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cohaptics.device import scan

    positive("--timeout", args.timeout)
    found = asyncio.run(scan(args.timeout, name=args.name))
    if not found:
        raise DeviceNotFoundError("no RecyGlide found advertising over BLE in %g s: is it powered, in range "
                                  "and not connected to another host?" % args.timeout)
    if args.json:
        print(json.dumps([{"name": f.name, "address": f.address, "rssi": f.rssi} for f in found]))
        return 0
    print("%-20s %-18s %s" % ("name", "address", "rssi"))
    for f in found:
        print(f)
    return 0
