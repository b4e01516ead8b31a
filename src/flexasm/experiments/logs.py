"""Import a real robot's log into a recording, with the sidecar of a known scenario (`flexasm log import`).

The conversion itself is `flexasm.robot.log_import`; this module adds what the
scenario library knows (parts, grasp, nominal pose), which is why it sits above
`flexasm.sim`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexasm.errors import InputFileError
from flexasm.robot.log_import import import_log
from flexasm.robot.recording import Recording, RecordingMeta
from flexasm.experiments.scripted_run import recording_meta, robot_info
from flexasm.sim.scenarios import get_scenario
from flexasm.sim.workcell import ArmConfig


def import_robot_log(source: Path, out: Path, scenario: str | None = None, topic: str = "/joint_states",
                     overwrite: bool = False) -> int:
    """Convert a CSV or ROS 2 bag of an iiwa into a recording; returns the number of measurements."""
    if not Path(source).exists():
        raise InputFileError(source, "no such file or folder")
    if scenario is not None:
        meta = recording_meta(get_scenario(scenario).build(), seed=None)
    else:
        meta = RecordingMeta(
            scenario="imported log (no scenario given)",
            robot=robot_info(ArmConfig()),
            parts={"held": {"name": "unknown"}, "environment": {"name": "unknown"}},
            H_AD=np.eye(4), H_BCbar=np.eye(4), seed=None)
    options = {"overwrite": overwrite}
    if Path(source).suffix.lower() != ".csv":
        options["topic"] = topic
    path = import_log(Path(source), Path(out), meta, **options)
    return len(Recording.load(path))
