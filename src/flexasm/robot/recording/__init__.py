"""The recording format (version 1): a run written to disk, to be replayed offline.

A recording is a directory::

    <name>/
      meta.json               what was run: robot, parts, grasp, rates, noise, seed
      measurements.parquet    what the estimator may see: t, q, dq, tau_ext, one camera blob
      ground_truth.parquet    optional, evaluation only: true H_BC, H_BD, contact force
      commands.parquet        optional: the impedance targets that were commanded

`docs/recording-format.md` documents every column and field. The modules by role:

- `layout`: file and column names;
- `meta`: the `meta.json` sidecar (`RecordingMeta` and its parts) and its validation;
- `writer`: `RecordingWriter`, atomic (a crash leaves no half recording);
- `reader`: `Recording.load` and the measurements as a sequence.
"""

from flexasm.robot.recording.layout import (
    COMMANDS_FILE,
    FORMAT,
    GROUND_TRUTH_FILE,
    MEASUREMENTS_FILE,
    META_FILE,
    VERSION,
)
from flexasm.robot.recording.meta import (
    PART_ROLES,
    Noise,
    PartInfo,
    Rates,
    RecordingMeta,
    RobotInfo,
)
from flexasm.robot.recording.reader import MeasurementSequence, Recording
from flexasm.robot.recording.writer import RecordingWriter

__all__ = [
    "COMMANDS_FILE",
    "FORMAT",
    "GROUND_TRUTH_FILE",
    "MEASUREMENTS_FILE",
    "META_FILE",
    "PART_ROLES",
    "VERSION",
    "MeasurementSequence",
    "Noise",
    "PartInfo",
    "Rates",
    "Recording",
    "RecordingMeta",
    "RecordingWriter",
    "RobotInfo",
]
