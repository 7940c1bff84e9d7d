"""``cohaptics node KIND --layout FILE``: a node's part of the simulated cell
(see cohaptics.cell.simnodes). The layout file's ``extra`` holds what the
launcher chose for this run: the tracker's UDP ports (``udp_ports``) and the
recorder's output file (``log``)."""

from __future__ import annotations

import argparse
from typing import Any, Dict

from cohaptics.errors import ConfigError

from ._node_parts import Part, name_list, recorder_part


def _bridge_keys(layout: Any) -> Dict[str, Any]:
    from cohaptics.cell.simnodes import bridge_keys

    return bridge_keys(layout)


def _ports(layout: Any) -> Dict[str, int]:
    ports = layout.extra.get("udp_ports")
    if not isinstance(ports, dict) or set(ports) != {w.name for w in layout.workers}:
        raise ConfigError("the layout has no UDP port per worker: write it with 'cohaptics cell'")
    return {w: int(p) for w, p in ports.items()}


def build_layout_part(args: argparse.Namespace, bus: Any, keys: Any) -> Part:
    from cohaptics.cell import simnodes
    from cohaptics.cell.config import CellKeys
    from cohaptics.cell.world import CellLayout

    layout = CellLayout.load(args.layout)
    ck = CellKeys.from_store(simnodes.roster_of(layout), create=args.create_keys)
    if args.kind == "robot":
        if not args.name:
            raise ConfigError("cohaptics node robot --layout needs --name, one of %s"
                              % ", ".join(r.name for r in layout.robots))
        node = simnodes.robot_node(layout, args.name, bus, keys, ck, haptics_lost=args.haptics_lost,
                                   rate_hz=args.rate)
        return Part([node], result=lambda: _robot_result(node))
    if args.kind == "haptics":
        group = simnodes.WorkerGroup(layout, name_list(args.worker, "--worker"), bus, keys, ck, _ports(layout),
                                     _bridge_keys(layout), device=args.device)
        # The models' clock starts with the cell's, not at process start-up.
        return Part([group], result=group.result, step=group.step, on_go=lambda c: setattr(group, "t0", c.t0))
    if args.kind == "tracker":
        node = simnodes.tracker_node(layout, bus, keys, ck, _ports(layout), _bridge_keys(layout))
        return Part([node], result=lambda: {"unknown_at_end": dict(node.unknown)})
    if args.kind == "recorder":
        from cohaptics.cell.recorder import RecorderNode

        node = RecorderNode(bus, keys, ck.robot, [w.name for w in layout.workers])
        return recorder_part(node, layout.extra.get("log") or args.out)
    raise ConfigError("cohaptics node %s has no part in a simulated cell (use router, tracker, robot, haptics, "
                      "recorder)" % args.kind)


def _robot_result(node: Any) -> Dict[str, Any]:
    s = node.stats
    task = node.goals.task
    return {"cycles": task.cycles, "placed": task.placed, "protective_stops": s.protective_stops,
            "haptics_lost_steps": s.haptics_lost_steps, "unknown_steps": dict(s.unknown_steps),
            "last_reason": s.last_reason}
