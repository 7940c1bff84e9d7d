"""``--live``, ``--live-port`` and ``--lsl``, shared by ``run`` and ``demo``:
the options, their checks, and the sinks they open."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from cohaptics.errors import ConfigError
from cohaptics.telemetry import Telemetry

__all__ = ["add_view_options", "check_view_options", "open_view_sinks"]

LIVE_PORT = 8765


def add_view_options(p: argparse.ArgumentParser, paced_note: str = "") -> None:
    p.add_argument("--live", action="store_true",
                   help="serve a live view for Foxglove (WebSocket on 127.0.0.1:--live-port, subprotocol "
                        "foxglove.sdk.v1; the layout file's path is printed)%s" % paced_note)
    p.add_argument("--live-port", type=int, default=LIVE_PORT, metavar="PORT",
                   help="port of the live view (default %d; 0: any free port)" % LIVE_PORT)
    p.add_argument("--lsl", nargs="?", const="local", choices=("local", "network"), default=None,
                   help="Lab Streaming Layer outlets for hand, TCP, d_RO, branch and cues (needs the 'lsl' "
                        "extra): 'local' (default) keeps discovery and data on this machine; 'network' uses "
                        "liblsl's own configuration (LSLAPICFG, lsl_api.cfg), e.g. the lab's LAN")


def check_view_options(args: argparse.Namespace) -> None:
    """One-line errors before anything is opened."""
    if not 0 <= args.live_port <= 65535:
        raise ConfigError("--live-port must be 0..65535, got %d" % args.live_port)


def _live(args: argparse.Namespace, kinematics: Any, apf: Any) -> Any:
    from cohaptics.liveview import open_live_view

    try:
        view = open_live_view(kinematics, d_at=apf.d_at, d_act=apf.d_act, port=args.live_port)
    except (RuntimeError, OSError) as e:  # the SDK reports a failed bind as RuntimeError
        raise ConfigError("cannot serve the live view on 127.0.0.1:%d (%s): pick another --live-port"
                          % (args.live_port, str(e).splitlines()[0] if str(e) else type(e).__name__)) from None
    from cohaptics.liveview.layout import layout_path

    print("live view: %s  (Foxglove: Open connection -> Foxglove WebSocket; layout %s)" % (view.url, layout_path()),
          file=sys.stderr)
    return view


def _lsl(args: argparse.Namespace, rate_hz: float) -> Any:
    from cohaptics import extras

    extras.require("pylsl", extras.LSL, "LSL outlets (--lsl)")
    import pylsl

    from cohaptics.lsl import LOOPBACK_CONFIG, STREAMS, open_lsl

    if args.lsl == "local":  # before liblsl's first use, which reads the configuration once
        pylsl.set_config_content(LOOPBACK_CONFIG)
    sink = open_lsl(rate_hz)
    where = ("discovered on this machine only; liblsl binds the data ports on every interface"
             if args.lsl == "local" else "liblsl's configuration")
    print("LSL outlets (%s): %s" % (where, ", ".join("cohaptics." + s for s in STREAMS)), file=sys.stderr)
    return sink


def open_view_sinks(args: argparse.Namespace, kinematics: Any, apf: Any, rate_hz: float) -> Telemetry:
    """The sinks the options ask for (an empty Telemetry for none). If one
    fails to open, those already open are closed before the error goes up."""
    tel = Telemetry()
    try:
        if args.live:
            tel.add(_live(args, kinematics, apf))
        if args.lsl:
            tel.add(_lsl(args, rate_hz))
    except BaseException:
        tel.close()
        raise
    return tel
