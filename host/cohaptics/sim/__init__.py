"""Simulation of the paper's experiments with the firmware in the loop.

The worker in every simulation is a MODEL (:mod:`cohaptics.sim.worker`),
not a human subject. Entry points::

    from cohaptics.sim import run_experiment, write_outputs
    result = run_experiment(3, seeds=[0])       # experiment 3, one seed
    files = write_outputs(result, "out/")       # table, metrics.json, plots, report.md
    print(files["table"])

Modules: worker (the hand model and its parameters), scenarios (cell
geometry, robot task, per-experiment settings), runner (the 100 Hz loop:
tracker -> APF controller (or SSM) -> renderer -> protocol frames -> radio
link model -> emulated RecyGlide -> worker), metrics (the paper's metrics,
paired tests), effects (effect sizes against the paper), sensitivity (the
worker-parameter sweep), link (radio link model and sweep), exp4 (SSM vs
APF), freedrive (FDCM and guide() exercised), plots, report, sweep_report.
"""

from .metrics import PAPER_EXP3, collab_metrics, paired_test
from .runner import ExperimentResult, RunTrace, run_exp1, run_exp2, run_exp3, run_experiment
from .scenarios import Exp1Scenario, Exp2Scenario, Exp3Scenario
from .worker import MODEL_NOTICE, CirclingWorker, Percept, TaskWorker, WorkerParams

__all__ = [
    "MODEL_NOTICE",
    "PAPER_EXP3",
    "WorkerParams",
    "Percept",
    "TaskWorker",
    "CirclingWorker",
    "Exp1Scenario",
    "Exp2Scenario",
    "Exp3Scenario",
    "RunTrace",
    "ExperimentResult",
    "run_exp1",
    "run_exp2",
    "run_exp3",
    "run_experiment",
    "write_outputs",
    "collab_metrics",
    "paired_test",
]


def write_outputs(result, out_dir, command: str = "cohaptics") -> dict:
    """See :func:`cohaptics.sim.report.write_outputs` (imported lazily: it
    pulls in matplotlib)."""
    from .report import write_outputs as _w

    return _w(result, out_dir, command)
