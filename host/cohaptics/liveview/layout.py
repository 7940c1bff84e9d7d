"""The Foxglove layout for the live view, built from the topics it shows.

The shipped file (package data: ``cohaptics/data/foxglove/cohaptics-layout.json``,
:func:`layout_path` finds it in an installed wheel too) is this layout
written out (a test checks they agree); regenerate it after changing the
topics or the panels with::

    python -m cohaptics.liveview.layout > host/cohaptics/data/foxglove/cohaptics-layout.json

It opens a live view and a recording alike: both carry the same channels.

Left: the 3D scene. Right, top to bottom: d_RO against d_AT / d_ACT, TCP
speed, the controller branch; then the device: contact position and depth,
motor duty, link and session indicators.
"""

from __future__ import annotations

import json
from typing import Any, Dict, List

import foxglove.layouts as fl

from cohaptics.control import APFConfig

from . import topics
from .scene import FRAME

__all__ = ["layout", "layout_json", "layout_path", "LAYOUT_RESOURCE"]

LAYOUT_RESOURCE = ("data", "foxglove", "cohaptics-layout.json")  # under the cohaptics package


def layout_path() -> str:
    """Where the shipped layout file is, in this installation (a clone or a wheel)."""
    from importlib import resources

    return str(resources.files("cohaptics").joinpath(*LAYOUT_RESOURCE))


def _plot(title: str, series: List[tuple], unit: str) -> fl.PlotPanel:
    paths = [fl.PlotSeries(value=value, label=label, enabled=True) for value, label in series]
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths, y_axis_label=unit, show_legend=True,
                                                          time_window_mode="sliding", following_view_width=30.0))


def _indicator(title: str, path: str, good: str) -> fl.IndicatorPanel:
    rule = fl.IndicatorRule(operator="=", raw_value=good, color="#2ca02c", label=good)
    return fl.IndicatorPanel(title=title, config=fl.IndicatorConfig(path=path, style="background", rules=[rule],
                                                                    fallback_color="#d62728"))


def _col(*panels: Any) -> fl.SplitContainer:
    return fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in panels])


def layout(cfg: APFConfig | None = None) -> fl.Layout:
    """The live view's layout (thresholds drawn from ``cfg``, default the APF's)."""
    cfg = cfg or APFConfig()
    c, d = topics.CONTROL, topics.DEVICE
    scene = fl.ThreeDeePanel(title="cell (base frame)", config=fl.ThreeDeeConfig(
        follow_tf=FRAME, topics={topics.SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    d_ro = _plot("d_RO (d_AT %.2f m, d_ACT %.2f m)" % (cfg.d_at, cfg.d_act),
                 [(c + ".d_ro", "d_RO"), ("%g" % cfg.d_at, "d_AT"), ("%g" % cfg.d_act, "d_ACT")], "m")
    speed = _plot("TCP speed", [(c + ".speed", "speed")], "m/s")
    branch = _plot("branch: 0 position, 1 collision_I, 2 collision_II, 3 fdcm, 4 protective stop",
                   [(c + ".branch_code", "branch")], "")
    contact = _plot("contact", [(d + ".rendered.position_mm", "position"), (d + ".rendered.depth_mm", "depth"),
                                (d + ".setpoint.position_mm", "position sent")], "mm")
    duty = _plot("motor duty", [(d + ".rendered.m1", "m1"), (d + ".rendered.m2", "m2")], "%")
    states = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=_indicator("link", d + ".link", "up")),
        fl.SplitItem(content=_indicator("session", d + ".auth", "ok")),
        fl.SplitItem(content=_indicator("cues", d + ".haptics_ok", "true"))])
    events = fl.RawMessagesPanel(title="events", config=fl.RawMessagesConfig(topic_path=topics.EVENTS))
    right = _col(d_ro, speed, branch, contact, duty, states, events)
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=right)]))


def layout_json(cfg: APFConfig | None = None) -> str:
    """The layout as the indented JSON the repository ships."""
    data: Dict[str, Any] = json.loads(layout(cfg).to_json())
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":  # pragma: no cover - the regeneration command in the docstring
    print(layout_json(), end="")
