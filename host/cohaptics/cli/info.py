"""``cohaptics info``: versions, capabilities, config and status of a RecyGlide."""

from __future__ import annotations

import argparse
import asyncio
import json

import cohaptics_protocol as P

from ._device import add_device_options, connection_strings, open_device

EPILOG = """examples:
  cohaptics info -d serial:/dev/ttyUSB0
  cohaptics info -d ble:RecyGlide
  cohaptics info -d serial:/dev/pts/3 --json      # machine-readable
  cohaptics info -d emu:                          # the in-process emulator
"""


def register(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("info", help="show versions, capabilities and config of a RecyGlide",
                       description=__doc__, epilog=EPILOG + "\nconnection strings (-d):\n" + connection_strings(), formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return asyncio.run(_run(args))


async def _run(args: argparse.Namespace) -> int:
    import cohaptics

    dev = await open_device(args)
    try:
        caps = dev.caps
        cfg = await dev.get_all_config()
        st = await dev.get_status()
    finally:
        await dev.close()
    if args.json:
        print(json.dumps({
            "device": dev.name, "sdk": cohaptics.__version__, "sdk_protocol": "%d.%d" % (P.PROTO_MAJOR, P.PROTO_MINOR),
            "capabilities": caps.as_dict(), "config": cfg,
            "status": {"state": st.state, "flags": st.flags, "position_mm": st.position_mm,
                       "depth_mm": st.depth_mm, "m1": st.m1, "m2": st.m2, "slot": st.slot,
                       "frame_errors": st.frame_errors, "envelope_errors": st.envelope_errors,
                       "battery": st.battery, "uptime_ms": st.uptime_ms},
        }, indent=2))
        return 0
    feats = [n for n, on in (("persist", caps.persist), ("battery", caps.battery), ("auth", caps.auth),
                             ("auth-required", caps.auth_required)) if on]
    print("device      %s" % dev.name)
    print("firmware    %s" % caps.firmware_version)
    print("protocol    %s (this SDK: %d.%d, cohaptics %s)" % (caps.protocol, P.PROTO_MAJOR, P.PROTO_MINOR,
                                                              cohaptics.__version__))
    print("features    %s" % (", ".join(feats) or "none"))
    print("slots       built-in 1..%d (%s), user %d..%d, up to %s segments each"
          % (P.BUILTIN_SLOTS, " ".join(P.SLOT_NAMES[s] for s in sorted(P.SLOT_NAMES)),
             caps.user_slots.start, caps.user_slots.stop - 1, caps.max_segments))
    print("hardware    stroke %s mm, depth %s mm, %s motors, %s servos"
          % (caps.stroke_mm, caps.depth_max_mm, caps.motors, caps.servos))
    print("status      %s" % st)
    flags = [n for n, on in (("link-lost-since-boot", st.link_lost), ("clamped", st.clamped),
                             ("config-defaulted", st.config_defaulted),
                             ("envelope-fault", st.envelope_fault)) if on]
    print("            flags: %s; errors: %d frames, %d envelopes; battery %s"
          % (", ".join(flags) or "none", st.frame_errors, st.envelope_errors,
             "%d %%" % st.battery if st.battery is not None else "unknown"))
    print("config")
    for key, name, lo, hi, default in P.CONFIG_KEYS:
        v = cfg[name]
        print("  %-18s %7d   (%d..%d, default %d)%s" % (name, v, lo, hi, default, "" if v == default else "  *"))
    return 0
