"""MCAP recordings of control runs: what a file holds (schemas), the
recorder (a telemetry Sink writing the live view's channels and an
analysis channel on its own thread) and the reader. The paper's metrics
from recordings are the simulator's (:mod:`cohaptics.sim.recorded`): this
package does not import ``sim``."""

from cohaptics.liveview.channels import cycle_row
from cohaptics.telemetry import ROW

from .schemas import ANALYSIS_TOPIC, BATCH
from .writer import McapRecorder, RecorderError
from .reader import Recording, RecordingError, RunLog, read_recording

__all__ = ["ANALYSIS_TOPIC", "BATCH", "ROW", "McapRecorder", "RecorderError", "cycle_row", "Recording",
           "RecordingError", "RunLog", "read_recording"]
