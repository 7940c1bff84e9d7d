"""``cohaptics config``: read, change and save a RecyGlide's configuration.

Values are integers in the units the key's name says (ms, um, us, tenths of a
degree). ``set`` changes RAM only; add ``--save`` (or run ``save``) to keep the
change across power cycles. ``list`` needs no device. Each device also
keeps a factory envelope (written by ``cohaptics flash``): a value outside it,
or one that contradicts the rest of the config, is refused by the device and
changes nothing; ``list`` shows the default envelope.
"""

from __future__ import annotations

import argparse
import asyncio

import cohaptics_protocol as P

from cohaptics.device import check_config_value, config_key
from cohaptics.errors import ConfigError, DeviceRejectedError
from ._device import add_device_options, open_device

EPILOG = """examples:
  cohaptics config list                                   # keys, ranges, defaults
  cohaptics config get -d serial:/dev/ttyUSB0             # every value
  cohaptics config get -d serial:/dev/ttyUSB0 link_timeout_ms slew_deg_s
  cohaptics config set -d ble:RecyGlide status_period_ms=20 m1_threshold_pct=25
  cohaptics config set -d ble:RecyGlide slew_deg_s=400 --save
  cohaptics config save -d serial:/dev/ttyUSB0
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("config", help="get, set or save device configuration",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    g = acts.add_parser("get", help="print values (all, or the keys named)", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_options(g)
    g.add_argument("keys", nargs="*", metavar="KEY", help="config key names (default: all)")
    s = acts.add_parser("set", help="change values: KEY=VALUE ...", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_options(s)
    s.add_argument("pairs", nargs="+", metavar="KEY=VALUE")
    s.add_argument("--save", action="store_true", help="also save to the device's flash")
    v = acts.add_parser("save", help="save the current config (and user patterns) to flash", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_options(v)
    acts.add_parser("list", help="list the keys with ranges and defaults (no device needed)", epilog=EPILOG,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=run, _parser=p)


def parse_pairs(pairs: list[str]) -> list[tuple[str, int]]:
    """'name=value' strings -> [(name, int)], checked against the protocol (ConfigError)."""
    out = []
    for text in pairs:
        name, sep, val = text.partition("=")
        name = name.strip()
        if not sep:
            raise ConfigError("expected KEY=VALUE, got %r (e.g. status_period_ms=20)" % text)
        key = config_key(name)
        try:
            value = int(val.strip(), 0)  # 0x.. and 0b.. too, which the SDK's int() would not take
        except ValueError:
            raise ConfigError("%s needs a whole number, got %r" % (name, val)) from None
        out.append((name, check_config_value(key, value)))
    return out


def run(args: argparse.Namespace) -> int:
    if args.action is None:
        args._parser.print_help()
        return 2
    if args.action == "list":
        env = P.default_envelope()["limits"]
        print("%-18s %8s %8s %8s   %s" % ("key", "min", "max", "default", "default factory envelope"))
        for key, name, lo, hi, default in P.CONFIG_KEYS:
            elo, ehi = env[key]
            print("%-18s %8d %8d %8d   %s" % (name, lo, hi, default,
                                             "%d..%d" % (elo, ehi) if (elo, ehi) != (lo, hi) else "-"))
        return 0
    if args.action == "set":
        args.parsed = parse_pairs(args.pairs)  # before touching the device
    elif args.action == "get":
        for k in args.keys:
            config_key(k)
    return asyncio.run(_run(args))


async def _run(args: argparse.Namespace) -> int:
    dev = await open_device(args)
    try:
        if args.action == "get":
            if args.keys:
                for k in args.keys:
                    print("%s=%d" % (k, await dev.get_config(k)))
            else:
                for k, v in (await dev.get_all_config()).items():
                    print("%s=%d" % (k, v))
        elif args.action == "set":
            for name, value in args.parsed:
                await _set_one(dev, name, value)
                print("%s=%d" % (name, await dev.get_config(name)))
            if args.save:
                await dev.save_config()
                print("saved")
        elif args.action == "save":
            await dev.save_config()
            print("saved")
    finally:
        await dev.close()
    return 0


async def _set_one(dev, name: str, value: int) -> None:
    # The device is the last line: it refuses values outside its factory
    # envelope or in conflict with the rest of its config; say which value.
    try:
        await dev.set_config(name, value)
    except DeviceRejectedError as e:
        if e.code == P.ERR_OUTSIDE_ENVELOPE:
            raise ConfigError("%s=%d is outside the factory envelope of %s (see 'cohaptics config list'; only "
                              "'cohaptics flash --envelope' changes it); nothing changed"
                              % (name, value, dev.name)) from None
        if e.code == P.ERR_CONFIG_CONFLICT:
            raise ConfigError("%s=%d conflicts with the other settings of %s (a pulse minimum at or above its "
                              "maximum, home past the stroke, or a linkage that cannot reach the contact "
                              "line); nothing changed" % (name, value, dev.name)) from None
        raise
