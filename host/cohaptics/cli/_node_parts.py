"""What one ``cohaptics node`` process runs (a :class:`Part`: start, run
paced, close) and the helpers both the real nodes (``cli/node.py``) and the
simulated cell's parts (``cli/_cell_nodes.py``) build them with. Below both,
so neither imports the other's internals."""

from __future__ import annotations

from typing import Any, Callable, Dict, List

from cohaptics.errors import ConfigError

__all__ = ["Part", "name_list", "recorder_part"]


def name_list(text: str, option: str, need: bool = True) -> List[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if need and not names:
        raise ConfigError("%s needs at least one name, e.g. %s w1,w2" % (option, option))
    return names



class Part:
    """What one node process runs: start(), run(control, rate) -> result, close()."""

    def __init__(self, nodes: List[Any], result: Callable[[], Dict[str, Any]] | None = None,
                 step: Callable[[float], None] | None = None, on_go: Callable[[Any], None] | None = None) -> None:
        self.nodes, self._result, self._step, self._on_go = nodes, result, step, on_go

    def start(self) -> None:
        for n in self.nodes:
            n.start()

    def run(self, control: Any, rate: float) -> Dict[str, Any]:
        from cohaptics.cell.simnodes import paced

        def step_all(dt: float) -> None:
            for n in self.nodes:
                n.step()
        if self._on_go is not None:
            self._on_go(control)
        pacing = paced(control, rate, self._step or step_all)
        out = dict(self._result() if self._result else {})
        out.update(pacing)
        return out

    def close(self) -> None:
        for n in self.nodes:
            n.close()



def recorder_part(node: Any, out: str, use_go: bool = True) -> Part:
    """A recorder node that saves its log to ``out`` when it ends; its
    clock's zero is the launcher's go time (``use_go``). Every verified
    state also goes to an MCAP file beside it (cell/mcap_sink.py)."""
    from pathlib import Path

    from cohaptics.cell.mcap_sink import McapCellSink

    mcap_path = str(Path(out).with_suffix(".mcap"))  # the whole cell, beside the metrics' log
    sink = McapCellSink(mcap_path)
    node.sinks.append(sink)

    def result() -> Dict[str, Any]:
        log = node.log()
        log.save(out)
        sink.close()
        return {"log": out, "mcap": mcap_path, "messages": sink.messages,
                "samples": {r: t.n for r, t in log.robots.items()}, "refused": node.refused}

    def on_go(control: Any) -> None:
        if use_go:
            node.t0 = control.t0
    return Part([node], result=result, on_go=on_go)
