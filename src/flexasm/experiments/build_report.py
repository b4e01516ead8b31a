"""The report of one build (`flexasm build PRODUCT --out DIR`): what was planned, what each skill did, how long
each task took against its prediction.

Files in DIR:

- `build.json`: the build's result (`BuildResult.to_json`, as `--json` prints it).
- `plan.json`: the validated plan's steps (moving and fixed parts, direction, tool, grasp, task type, skills),
  the fixture's turn, and the validation's result.
- `skills.csv`: one row per skill that ended, in the order they ended: path (`step/task type/skill/...`),
  name, level, outcome, robot time (s), reason.
- `tasks.png`: each task's robot time beside the validation's prediction, coloured by outcome.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

SKILL_COLUMNS = ("path", "skill", "level", "outcome", "time_s", "reason")


class SkillLog:
    """An `on_event` sink of the skill engine that keeps every skill's end (and passes events on)."""

    def __init__(self, then=None):
        self.rows: list[dict] = []
        self._level: dict[str, str] = {}
        self.then = then

    def __call__(self, event) -> None:
        kind, path, name, d = event
        if kind == "start":
            self._level[path] = d.get("level", "")
        elif kind == "end":
            self.rows.append({"path": path, "skill": name, "level": self._level.pop(path, ""),
                              "outcome": d["outcome"], "time_s": d["duration_s"], "reason": d["reason"]})
        if self.then is not None:
            self.then(event)


def write_report(result, log: SkillLog, out: Path) -> list[Path]:
    """Write the build's report files into the folder `out` (made by the caller); returns their paths."""
    out = Path(out)
    j = result.to_json()
    files = [out / "build.json", out / "plan.json", out / "skills.csv", out / "tasks.png"]
    files[0].write_text(json.dumps(j, indent=1))
    v = result.validation
    yaw = None if v is None or v.fixture_yaw is None else round(float(np.degrees(v.fixture_yaw)), 1)
    plan = {"product": result.product, "fixture_yaw_deg": yaw,
            "steps": [] if v is None else [s.to_json() for s in v.steps],
            "validation": None if v is None else v.to_json()}
    files[1].write_text(json.dumps(plan, indent=1, default=_plain))
    with open(files[2], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SKILL_COLUMNS)
        w.writeheader()
        w.writerows(log.rows)
    _tasks_figure(j, files[3])
    return files


def _plain(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


COLOURS = {"succeeded": "#4c9f50", "predicted": "#b0b0b0"}  # any other outcome: red


def _tasks_figure(j: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    predicted = {t["step"]: t["predicted_s"] for t in (j.get("validation") or {}).get("tasks", [])}
    rows = j["task_log"]
    steps = sorted(set(predicted) | {r["step"] for r in rows})
    done = {r["step"]: r for r in rows}
    fig, ax = plt.subplots(figsize=(8, 0.45 * max(len(steps), 2) + 1.4))
    y = np.arange(len(steps))
    ax.barh(y + 0.2, [predicted.get(s, 0.0) for s in steps], height=0.38, color=COLOURS["predicted"],
            label="predicted (validation)")
    ax.barh(y - 0.2, [done[s]["time_s"] if s in done else 0.0 for s in steps], height=0.38,
            color=[COLOURS["succeeded"] if s in done and done[s]["outcome"] == "succeeded" else "#c0392b"
                   for s in steps], label="executed (robot time)")
    labels = []
    for s in steps:
        r = done.get(s)
        kind = r["task_type"] if r else next((t["task_type"] for t in j["validation"]["tasks"] if t["step"] == s), "")
        labels.append(f"{s} {kind}" + ("" if r is None or r["outcome"] == "succeeded" else f" ({r['outcome']})"))
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    ok = "built" if j["success"] else "not built"
    ax.set_title(f"{j['product']}: {ok}, {j['tasks_succeeded']}/{j['tasks']} tasks, "
                 f"{j['execution_time_s']:.0f} s robot time")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
