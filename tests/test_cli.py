"""The `flexasm` command line as a user runs it: JSON output, errors, files."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXE = str(Path(sys.executable).parent / "flexasm")


def run(*args, cwd=None, env=None):
    e = dict(os.environ, **(env or {}))
    return subprocess.run([EXE, *args], capture_output=True, text=True, cwd=cwd, env=e, timeout=600)


def test_sim_run_json_prints_one_object_and_records(tmp_path):
    rec = tmp_path / "rec"
    r = run("sim", "run", "round-in-square", "--json", "--record", str(rec), "--plot", str(tmp_path / "p.png"))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)  # exactly one JSON object, nothing else on stdout
    for key in ["scenario", "inserted", "final_position_error_mm", "final_rotation_error_deg",
                "max_contact_force_n", "sim_seconds", "wall_seconds", "real_time_factor"]:
        assert key in out
    assert out["inserted"] is True
    assert (tmp_path / "p.png").stat().st_size > 1000

    from flexasm.robot.recording import Recording
    from flexasm.robot.replay import ReplayRobot

    recording = Recording.load(rec)
    assert len(recording) == out["n_measurements"]
    assert recording.ground_truth is not None
    replay = ReplayRobot(recording)
    m = replay.measure()
    assert m.q.shape == (7,) and np.all(np.isfinite(m.tau_ext))


@pytest.mark.parametrize("args, needle", [
    (["sim", "run", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
    (["sim", "run", "round-peg", "--offset", "1,2"], "--offset"),
    (["sim", "run", "round-peg", "--offset", "a,b,c"], "--offset"),
    (["log", "import", "/nonexistent/log.csv", "OUT"], "log.csv"),
    (["experiment", "moving-hole", "--smoke", "--out", "OUT", "--camera-error", "1,2"], "--camera-error"),
    (["experiment", "moving-hole", "--smoke", "--out", "OUT", "--camera-error", "1,2,nan"], "--camera-error"),
])
def test_bad_input_gives_one_line_and_exit_2(args, needle, tmp_path):
    r = run(*args, cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "OUT").exists()


def test_log_import_csv_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(50) / 33.0
    q = rng.normal(size=(50, 7))
    tau = rng.normal(size=(50, 7))
    header = ["t"] + [f"q_{i}" for i in range(7)] + [f"tau_ext_{i}" for i in range(7)]
    rows = np.column_stack([t, q, tau])
    csv = tmp_path / "log.csv"
    csv.write_text(",".join(header) + "\n" + "\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n")
    r = run("log", "import", str(csv), str(tmp_path / "rec"), "--scenario", "round-peg")
    assert r.returncode == 0, r.stderr
    from flexasm.robot.recording import Recording

    rec = Recording.load(tmp_path / "rec")
    assert np.allclose(rec.q, q) and np.allclose(rec.tau_ext, tau)
    assert rec.meta.scenario == "round-peg"


def test_sim_view_renders_png_or_says_why(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.setdefault("MUJOCO_GL", "osmesa")
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    r = subprocess.run([EXE, "sim", "view", "round-peg", "--out", str(tmp_path), "--width", "64", "--height", "48"],
                       capture_output=True, text=True, env=env, timeout=300)
    if r.returncode == 0:
        png = tmp_path / "round-peg_0000.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    else:
        assert r.returncode == 2 and "rendering unavailable" in r.stderr and "libosmesa6" in r.stderr
