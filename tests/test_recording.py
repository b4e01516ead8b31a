"""The recording format: round trips, atomic writing, validation, replay, log import."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from flexasm.errors import ConfigError, RecordingError
from flexasm.robot.interface import (
    CameraDetection,
    ImpedanceCommand,
    Measurement,
    Oscillation,
    RobotInterface,
    RobotStatus,
)
from flexasm.robot.log_import import finite_difference_velocity, import_csv, import_log, import_rosbag
from flexasm.robot.recording import (
    FORMAT,
    PartInfo,
    Recording,
    RecordingMeta,
    RecordingWriter,
    Rates,
    RobotInfo,
    Noise,
)
from flexasm.robot.recording import writer as recording_module
from flexasm.robot.replay import ReplayRobot

N = 7
K = 200
JOINTS = tuple(f"iiwa_joint_{i + 1}" for i in range(N))


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def make_meta(n: int = N, **changes) -> RecordingMeta:
    H_AD = np.eye(4)
    H_AD[2, 3] = 0.1
    H_BCbar = rot_z(0.3)
    H_BCbar[:3, 3] = (0.5, 0.1, 0.2)
    kw = dict(
        scenario="peg_in_hole_40mm",
        robot=RobotInfo(name="kuka_iiwa14", n_joints=n,
                        joint_names=JOINTS[:n] if n <= N else tuple(f"j{i}" for i in range(n)),
                        model_file="iiwa14.xml"),
        parts={
            "held": PartInfo(name="profile_40", generator={"kind": "profile", "width": 0.04, "length": 0.2},
                             mesh_sha256="a" * 64),
            "environment": PartInfo(name="fixture", mesh_file="parts/fixture.stl", mesh_sha256=None),
        },
        H_AD=H_AD,
        H_BCbar=H_BCbar,
        rates=Rates(measurement_hz=33.0, control_hz=1000.0, command_hz=33.0),
        noise=Noise(tau_sigma=0.5, tau_bias=tuple(0.01 * i for i in range(n)), lowpass_hz=20.0),
        seed=1234,
        extra={"note": "test", "nested": {"a": [1, 2]}},
    )
    kw.update(changes)
    return RecordingMeta(**kw)


def synthetic_measurements(rng: np.random.Generator, k: int = K, n: int = N) -> list[Measurement]:
    t = np.cumsum(rng.uniform(0.02, 0.04, size=k))
    out = []
    for i in range(k):
        dets = ()
        if i % 5 == 0:
            dets = (CameraDetection(t=t[i] - 0.005, u=rng.uniform(0, 1620), v=rng.uniform(0, 1220),
                                    fallback=bool(i % 10 == 0)),)
        out.append(
            Measurement(
                t=float(t[i]),
                q=rng.normal(size=n),
                dq=rng.normal(size=n),
                tau_ext=rng.normal(scale=5.0, size=n),
                detections=dets,
                frame_t=float(t[i] - 0.005) if dets or i % 2 == 0 else None,  # images with and without a blob
            )
        )
    return out


def write_recording(directory: Path, ms, meta=None, gt=0, cmds=0, rng=None) -> Path:
    meta = meta or make_meta()
    with RecordingWriter(directory, meta) as w:
        for m in ms:
            w.add_measurement(m)
        for i in range(gt):
            w.add_ground_truth(0.1 * i, rot_z(0.01 * i), rot_z(-0.02 * i), contact_force=float(i), penetration=1e-4 * i)
        for i in range(cmds):
            H = rot_z(0.05 * i)
            H[:3, 3] = (0.4, 0.0, 0.3 - 0.001 * i)
            w.add_command(0.5 * i, ImpedanceCommand(H_BD=H, stiffness=(1000.0 + i, 2, 3, 4, 5, 6), damping_ratio=0.9,
                                                    oscillation=Oscillation()))
    return directory


def assert_same_measurement(a: Measurement, b: Measurement):
    assert abs(a.t - b.t) <= 1e-12
    for x, y in ((a.q, b.q), (a.dq, b.dq), (a.tau_ext, b.tau_ext)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    assert (a.frame_t is None) == (b.frame_t is None)
    assert a.frame_t is None or abs(a.frame_t - b.frame_t) <= 1e-12
    assert len(a.detections) == len(b.detections)
    for da, db in zip(a.detections, b.detections):
        assert abs(da.t - db.t) <= 1e-12 and abs(da.u - db.u) <= 1e-12 and abs(da.v - db.v) <= 1e-12
        assert da.fallback == db.fallback and da.label == db.label


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture
def recorded(tmp_path, rng):
    ms = synthetic_measurements(rng)
    d = write_recording(tmp_path / "run", ms, gt=5, cmds=3)
    return d, ms


# --------------------------------------------------------------------------- round trips


def test_measurements_round_trip(recorded):
    d, ms = recorded
    rec = Recording.load(d)
    assert len(rec) == K and rec.q.shape == (K, N) and rec.dq.shape == (K, N) and rec.tau_ext.shape == (K, N)
    assert rec.n_nonfinite == 0
    got = list(rec.measurements)
    assert len(got) == K
    for a, b in zip(ms, got):
        assert_same_measurement(a, b)
    np.testing.assert_allclose(rec.t, [m.t for m in ms], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.tau_ext, np.stack([m.tau_ext for m in ms]), rtol=0, atol=1e-12)
    assert int(rec.det_present.sum()) == K // 5
    assert int(np.isfinite(rec.frame_t).sum()) == K // 2 + K // 10  # misses are kept: frames without a blob
    assert rec.measurements[-1].t == rec.t[-1]
    assert not rec.q.flags.writeable


def test_meta_round_trip(recorded):
    d, _ = recorded
    rec = Recording.load(d)
    assert rec.meta == make_meta().replace(created=rec.meta.created)
    raw = json.loads((d / "meta.json").read_text())
    assert raw["format"] == FORMAT and raw["version"] == 1
    assert raw["robot"]["joint_names"] == list(JOINTS)
    assert np.allclose(raw["H_AD"], rec.meta.H_AD)
    assert RecordingMeta.from_json(rec.meta.to_json()) == rec.meta


def test_ground_truth_and_commands_round_trip(recorded):
    d, _ = recorded
    rec = Recording.load(d)
    gt = rec.ground_truth
    assert gt is not None
    np.testing.assert_allclose(gt["t"], 0.1 * np.arange(5), atol=1e-15)
    for i in range(5):
        np.testing.assert_allclose(gt["H_BC"][i], rot_z(0.01 * i), atol=1e-15)
        np.testing.assert_allclose(gt["H_BD"][i], rot_z(-0.02 * i), atol=1e-15)
    np.testing.assert_allclose(gt["contact_force"], np.arange(5.0))
    np.testing.assert_allclose(gt["penetration"], 1e-4 * np.arange(5))
    cols = pq.read_schema(d / "ground_truth.parquet").names
    assert "H_BC_00" in cols and "H_BC_33" in cols and "H_BD_23" in cols
    assert rec.commands is not None and len(rec.commands) == 3
    t2, c2 = rec.commands[2]
    assert t2 == 1.0
    assert c2.stiffness == (1002.0, 2, 3, 4, 5, 6) and c2.damping_ratio == 0.9
    assert np.allclose(c2.H_BD[:3, 3], (0.4, 0.0, 0.298))
    assert c2.oscillation == Oscillation()


def test_optional_tables_absent(tmp_path, rng):
    d = write_recording(tmp_path / "r", synthetic_measurements(rng, k=3))
    rec = Recording.load(d)
    assert rec.ground_truth is None and rec.commands is None
    assert sorted(p.name for p in d.iterdir()) == ["measurements.parquet", "meta.json"]


def test_nan_rows_are_kept_and_counted(tmp_path, rng):
    ms = synthetic_measurements(rng, k=10)
    q = ms[4].q.copy()
    q[2] = np.nan
    ms[4] = Measurement(t=ms[4].t, q=q, dq=ms[4].dq, tau_ext=ms[4].tau_ext)
    tau = ms[6].tau_ext.copy()
    tau[0] = np.inf
    ms[6] = Measurement(t=ms[6].t, q=ms[6].q, dq=ms[6].dq, tau_ext=tau)
    rec = Recording.load(write_recording(tmp_path / "r", ms))
    assert rec.n_nonfinite == 2
    assert math.isnan(rec.q[4, 2]) and not rec.measurements[4].is_finite()


def test_bulk_add_measurements(tmp_path, rng):
    t = np.arange(50) * 0.03
    q, dq, tau = (rng.normal(size=(50, N)) for _ in range(3))
    with RecordingWriter(tmp_path / "b", make_meta()) as w:
        w.add_measurement(Measurement(t=-1.0, q=q[0], dq=dq[0], tau_ext=tau[0]))
        w.add_measurements(t, q, dq, tau)
    rec = Recording.load(tmp_path / "b")
    assert len(rec) == 51
    np.testing.assert_array_equal(rec.q[1:], q)
    np.testing.assert_array_equal(rec.t[1:], t)


# --------------------------------------------------------------------------- atomic writing


def test_exception_inside_context_leaves_nothing(tmp_path, rng):
    ms = synthetic_measurements(rng, k=5)
    with pytest.raises(ZeroDivisionError):
        with RecordingWriter(tmp_path / "run", make_meta()) as w:
            for m in ms:
                w.add_measurement(m)
            1 / 0
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_overwrite_refused_by_default_and_replaces_when_asked(tmp_path, rng, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(recording_module, "_renameat2_exchange", lambda a, b: False)
    d = write_recording(tmp_path / "run", synthetic_measurements(rng, k=5))
    with pytest.raises(RecordingError, match="not empty"):
        RecordingWriter(d, make_meta())
    assert len(Recording.load(d)) == 5
    ms = synthetic_measurements(rng, k=8)
    with RecordingWriter(d, make_meta(), overwrite=True) as w:
        for m in ms:
            w.add_measurement(m)
    assert len(Recording.load(d)) == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary left behind
    ref = tmp_path / "ref"
    ref.mkdir()
    assert d.stat().st_mode & 0o777 == ref.stat().st_mode & 0o777  # the umask applies, not mkdtemp's 0700


def test_overwrite_never_replaces_a_foreign_directory(tmp_path, rng):
    d = tmp_path / "home"
    d.mkdir()
    (d / "thesis.tex").write_text("precious")
    with pytest.raises(RecordingError, match="not a flexasm recording"):
        RecordingWriter(d, make_meta(), overwrite=True)
    assert (d / "thesis.tex").read_text() == "precious"


def test_empty_existing_directory_is_used(tmp_path, rng):
    d = tmp_path / "empty"
    d.mkdir()
    write_recording(d, synthetic_measurements(rng, k=2))
    assert len(Recording.load(d)) == 2


def test_writer_rejects_bad_input(tmp_path, rng):
    w = RecordingWriter(tmp_path / "x", make_meta())
    m = synthetic_measurements(rng, k=2)
    w.add_measurement(m[1])
    with pytest.raises(RecordingError, match="not after"):
        w.add_measurement(m[0])
    with pytest.raises(RecordingError, match="n_joints is 7"):
        w.add_measurement(Measurement(t=99.0, q=np.zeros(6), dq=np.zeros(7), tau_ext=np.zeros(7)))
    two = (CameraDetection(t=100.0, u=1, v=2), CameraDetection(t=100.0, u=3, v=4))
    with pytest.raises(RecordingError, match="at most one"):
        w.add_measurement(Measurement(t=100.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7), detections=two))
    w.add_ground_truth(0.0, np.eye(4), np.eye(4), 0.0, depth=0.0)
    with pytest.raises(RecordingError, match="extra columns"):
        w.add_ground_truth(0.1, np.eye(4), np.eye(4), 0.0, other=0.0)
    w.abort()
    with pytest.raises(RecordingError, match="closed"):
        w.add_measurement(m[1])
    assert not (tmp_path / "x").exists()
    with pytest.raises(RecordingError, match="no measurements"):
        RecordingWriter(tmp_path / "y", make_meta()).close()
    assert not (tmp_path / "y").exists()


# --------------------------------------------------------------------------- validation


def rewrite_without(path: Path, column: str):
    table = pq.read_table(path)
    pq.write_table(table.drop_columns([column]), path)


def test_missing_column_names_file_and_column(recorded):
    d, _ = recorded
    rewrite_without(d / "measurements.parquet", "tau_ext_3")
    with pytest.raises(RecordingError) as e:
        Recording.load(d)
    assert "measurements.parquet: missing column tau_ext_3" in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_ground_truth_column(recorded):
    d, _ = recorded
    rewrite_without(d / "ground_truth.parquet", "H_BC_12")
    with pytest.raises(RecordingError, match=r"ground_truth\.parquet: missing column H_BC_12"):
        Recording.load(d)


def test_joint_count_mismatch(recorded):
    d, _ = recorded
    for c in ("q_6", "dq_6", "tau_ext_6"):
        rewrite_without(d / "measurements.parquet", c)
    with pytest.raises(RecordingError, match=r"measurements\.parquet: columns describe 6 joints .*n_joints is 7"):
        Recording.load(d)


def test_meta_n_joints_mismatch(recorded):
    d, _ = recorded
    raw = json.loads((d / "meta.json").read_text())
    raw["robot"]["n_joints"] = 6
    raw["robot"]["joint_names"] = raw["robot"]["joint_names"][:6]
    raw["noise"]["tau_bias"] = raw["noise"]["tau_bias"][:6]
    (d / "meta.json").write_text(json.dumps(raw))
    with pytest.raises(RecordingError, match=r"measurements\.parquet: columns describe 7 joints"):
        Recording.load(d)


def test_corrupt_meta_json(recorded):
    d, _ = recorded
    (d / "meta.json").write_text('{"format": "flexasm-recording", "version": 1,')
    with pytest.raises(RecordingError, match=r"meta\.json: not valid JSON"):
        Recording.load(d)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda r: r.pop("scenario"), "scenario"),
        (lambda r: r["robot"].pop("joint_names"), "robot.joint_names"),
        (lambda r: r["parts"].pop("held"), "parts.held"),
        (lambda r: r["rates"].pop("measurement_hz"), "rates.measurement_hz"),
        (lambda r: r.update(seed="abc"), "seed"),
        (lambda r: r.update(H_AD=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "H_AD"),
        (lambda r: r.update(H_BCbar=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "H_BCbar"),
        (lambda r: r["robot"].update(n_joints="7"), "robot.n_joints"),
        (lambda r: r["noise"].update(tau_bias=[0.0]), "noise.tau_bias"),
        (lambda r: r.update(format="something-else"), "format"),
    ],
)
def test_bad_meta_field_names_file_and_field(recorded, edit, field):
    d, _ = recorded
    raw = json.loads((d / "meta.json").read_text())
    edit(raw)
    (d / "meta.json").write_text(json.dumps(raw))
    with pytest.raises(RecordingError) as e:
        Recording.load(d)
    msg = str(e.value)
    assert msg.startswith(f"{d / 'meta.json'}: field {field}") and "\n" not in msg


def test_newer_version_refused(recorded):
    d, _ = recorded
    raw = json.loads((d / "meta.json").read_text())
    raw["version"] = 2
    raw.pop("robot")  # a newer format may rename fields: the version must be the reason given
    (d / "meta.json").write_text(json.dumps(raw))
    with pytest.raises(RecordingError, match=r"meta\.json: field version: .*version 2 is newer.*upgrade flexasm"):
        Recording.load(d)


def test_missing_directory_and_meta(tmp_path, recorded):
    with pytest.raises(RecordingError, match="no such recording directory"):
        Recording.load(tmp_path / "nope")
    d, _ = recorded
    (d / "meta.json").unlink()
    with pytest.raises(RecordingError, match=r"meta\.json: missing"):
        Recording.load(d)


def test_unreadable_parquet(recorded):
    d, _ = recorded
    (d / "measurements.parquet").write_bytes(b"this is not parquet at all")
    with pytest.raises(RecordingError, match=r"measurements\.parquet: unreadable parquet file") as e:
        Recording.load(d)
    assert "\n" not in str(e.value)


def test_non_monotonic_time(recorded):
    d, _ = recorded
    table = pq.read_table(d / "measurements.parquet")
    t = table.column("t").to_numpy().copy()
    t[10] = t[9]
    import pyarrow as pa

    table = table.set_column(table.column_names.index("t"), "t", pa.array(t))
    pq.write_table(table, d / "measurements.parquet")
    with pytest.raises(RecordingError,
                       match=r"measurements\.parquet: column t: time not strictly increasing at row 10"):
        Recording.load(d)


def test_meta_from_plain_dicts():
    ref = make_meta()
    meta = RecordingMeta(
        scenario=ref.scenario,
        robot={"name": "kuka_iiwa14", "n_joints": N, "joint_names": list(JOINTS), "model_file": "iiwa14.xml"},
        parts={role: p.to_dict() for role, p in ref.parts.items()},
        H_AD=ref.H_AD,
        H_BCbar=ref.H_BCbar,
        rates={"measurement_hz": 33.0, "control_hz": 1000.0, "command_hz": 33.0},
        noise={"tau_sigma": 0.5, "tau_bias": list(ref.noise.tau_bias), "lowpass_hz": 20.0},
        seed=1234,
        extra=dict(ref.extra),
        created=ref.created,
    )
    assert meta == ref and isinstance(meta.robot, RobotInfo) and meta.robot.joint_names == JOINTS
    short = make_meta(robot={"name": "x", "n_joints": 1, "joint_names": ["a"]}, noise={}, rates={"measurement_hz": 10})
    assert short.robot.model_file is None and short.noise == Noise() and short.rates.control_hz is None
    with pytest.raises(RecordingError, match=r"meta\.json: field robot\.joint_names: missing"):
        make_meta(robot={"name": "x", "n_joints": 1})
    with pytest.raises(RecordingError, match=r"field parts\.environment\.mesh_sha256: expected 64"):
        make_meta(parts={"held": {"name": "peg", "generator": "peg"},
                         "environment": {"name": "h", "mesh_file": "h.stl", "mesh_sha256": "XYZ"}})


def test_meta_validation_in_code():
    with pytest.raises(RecordingError, match=r"meta\.json: field H_AD: rotation"):
        make_meta(H_AD=np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(RecordingError, match=r"field robot\.joint_names: has 2 names"):
        RobotInfo(name="x", n_joints=3, joint_names=("a", "b"))
    with pytest.raises(RecordingError, match="field extra"):
        make_meta(extra={"x": float("nan")})
    with pytest.raises(RecordingError, match="parts.environment"):
        make_meta(parts={"held": PartInfo(name="peg", generator="peg")})


# --------------------------------------------------------------------------- replay


def test_replay_robot(recorded):
    d, ms = recorded
    robot = ReplayRobot(d)
    assert isinstance(robot, RobotInterface)
    assert robot.n_joints == N and len(robot) == K
    np.testing.assert_array_equal(robot.H_AD, make_meta().H_AD)
    assert robot.status is RobotStatus.OK
    got = []
    while robot.status is RobotStatus.OK:
        got.append(robot.measure())
        if len(got) == 3:
            robot.command(ImpedanceCommand(H_BD=np.eye(4)))
    assert robot.status is RobotStatus.ENDED
    assert len(got) == K
    for a, b in zip(ms, got):
        assert_same_measurement(a, b)
    with pytest.raises(EOFError):
        robot.measure()
    assert len(robot.received_commands) == 1 and robot.received_commands[0][0] == ms[2].t
    assert len(robot.recorded_commands) == 3
    robot.rewind()
    assert robot.status is RobotStatus.OK
    again = list(robot)
    assert len(again) == K and robot.status is RobotStatus.ENDED
    assert_same_measurement(again[-1], ms[-1])


# --------------------------------------------------------------------------- CSV import


def csv_data(rng, k=30, n=N):
    t = 0.03 * np.arange(k) + 10.0
    q = np.cumsum(rng.normal(scale=0.01, size=(k, n)), axis=0)
    dq = rng.normal(size=(k, n))
    tau = rng.normal(size=(k, n))
    return t, q, dq, tau


def write_csv(path: Path, t, q, dq, tau, naming="short", base=0, extra_col=True):
    n = q.shape[1]
    names = {"short": ("t", "q", "dq", "tau_ext"), "ros": ("time", "position", "velocity", "effort")}[naming]
    header = [names[0]]
    for prefix, block in zip(names[1:], (q, dq, tau)):
        if block is not None:
            header += [f"{prefix}_{i + base}" for i in range(n)]
    if extra_col:
        header.append("gripper_width")
    lines = [",".join(header)]
    for k in range(len(t)):
        row = [repr(float(t[k]))]
        for block in (q, dq, tau):
            if block is not None:
                row += [repr(float(x)) for x in block[k]]
        if extra_col:
            row.append("0.05")
        lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("naming, base", [("short", 0), ("ros", 1)])
def test_csv_import_with_velocities(tmp_path, rng, naming, base):
    t, q, dq, tau = csv_data(rng)
    src = write_csv(tmp_path / "log.csv", t, q, dq, tau, naming=naming, base=base)
    out = import_csv(src, tmp_path / "rec", make_meta())
    rec = Recording.load(out)
    np.testing.assert_allclose(rec.t, t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.q, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.dq, dq, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.tau_ext, tau, rtol=0, atol=1e-12)
    info = rec.meta.extra["import"]
    assert info["kind"] == "csv" and info["velocities"] == "column" and info["ignored_columns"] == ["gripper_width"]
    assert rec.meta.extra["note"] == "test"


def test_csv_import_finite_differences(tmp_path, rng):
    t, q, _, tau = csv_data(rng)
    t[5:] += 0.004  # one irregular step: the actual spacing is used
    src = write_csv(tmp_path / "log.csv", t, q, None, tau, naming="ros")
    rec = Recording.load(import_log(src, tmp_path / "rec", make_meta()))
    expected = np.empty_like(q)
    expected[1:] = (q[1:] - q[:-1]) / (t[1:] - t[:-1])[:, None]
    expected[0] = expected[1]
    np.testing.assert_allclose(rec.dq, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(finite_difference_velocity(t, q)[5], (q[5] - q[4]) / 0.034, rtol=1e-9)
    assert rec.meta.extra["import"]["velocities"] == "finite_difference"


def test_csv_non_numeric_cell_names_line_and_column(tmp_path, rng):
    t, q, dq, tau = csv_data(rng, k=5)
    src = write_csv(tmp_path / "log.csv", t, q, dq, tau)
    lines = src.read_text().splitlines()
    cells = lines[3].split(",")
    cells[1 + N + 2] = "abc"  # dq_2 on file line 4
    lines[3] = ",".join(cells)
    src.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=r"log\.csv: line 4, column dq_2: 'abc' is not a number"):
        import_csv(src, tmp_path / "rec", make_meta())
    assert not (tmp_path / "rec").exists()


def test_csv_missing_column_and_joint_count(tmp_path, rng):
    t, q, dq, tau = csv_data(rng, k=5)
    src = write_csv(tmp_path / "log.csv", t, q, dq, tau)
    lines = src.read_text().splitlines()
    header = lines[0].split(",")
    j = header.index("tau_ext_3")
    src.write_text("\n".join(",".join(c for i, c in enumerate(line.split(",")) if i != j) for line in lines) + "\n")
    with pytest.raises(RecordingError, match=r"log\.csv: line 1 \(header\): missing column tau_ext_3 \(or effort_3\)"):
        import_csv(src, tmp_path / "rec", make_meta())
    with pytest.raises(RecordingError, match=r"log\.csv: line 1 \(header\): column q_6 is beyond the robot's 6 joints"):
        import_csv(write_csv(tmp_path / "log.csv", t, q, dq, tau), tmp_path / "rec", make_meta(n=6))
    src = write_csv(tmp_path / "log.csv", t, q, dq, tau)
    src.write_text(src.read_text().replace("t,q_0", "stamp,q_0"))
    with pytest.raises(RecordingError, match=r"missing column t \(or time\)"):
        import_csv(src, tmp_path / "rec", make_meta())


def test_csv_time_not_increasing(tmp_path, rng):
    t, q, dq, tau = csv_data(rng, k=5)
    t[3] = t[2]
    src = write_csv(tmp_path / "log.csv", t, q, dq, tau)
    with pytest.raises(RecordingError, match=r"line 5, column t: time .* is not after"):
        import_csv(src, tmp_path / "rec", make_meta())


def test_import_log_dispatch_errors(tmp_path, rng):
    bad = tmp_path / "log.xlsx"
    bad.write_text("x")
    with pytest.raises(RecordingError, match="unknown log kind"):
        import_log(bad, tmp_path / "rec", make_meta())
    with pytest.raises(RecordingError, match="no such file"):
        import_log(tmp_path / "missing.csv", tmp_path / "rec", make_meta())
    t, q, dq, tau = csv_data(rng, k=3)
    src = write_csv(tmp_path / "log.csv", t, q, dq, tau)
    with pytest.raises(ConfigError, match="topic"):
        import_log(src, tmp_path / "rec", make_meta(), topic="/joint_states")


# --------------------------------------------------------------------------- ROS 2 bag import


def write_bag(path: Path, t_ns, q, dq, tau, names_order, extra_joint=True, with_velocity=True):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9) as writer:
        conn = writer.add_connection("/lbr/joint_states", JointState.__msgtype__, typestore=ts)
        other = writer.add_connection("/other", "std_msgs/msg/Header", typestore=ts)
        for k, stamp in enumerate(t_ns):
            names = [JOINTS[i] for i in names_order]
            pos, vel, eff = list(q[k, names_order]), list(dq[k, names_order]), list(tau[k, names_order])
            if extra_joint:
                names.insert(2, "gripper_finger")
                pos.insert(2, 0.01)
                vel.insert(2, 0.0)
                eff.insert(2, 0.0)
            msg = JointState(
                header=Header(stamp=Time(sec=int(stamp // 10**9), nanosec=int(stamp % 10**9)), frame_id=""),
                name=names,
                position=np.array(pos, dtype=np.float64),
                velocity=np.array(vel if with_velocity else [], dtype=np.float64),
                effort=np.array(eff, dtype=np.float64),
            )
            writer.write(conn, int(stamp) + 1000, ts.serialize_cdr(msg, JointState.__msgtype__))
            writer.write(other, int(stamp) + 2000, ts.serialize_cdr(msg.header, "std_msgs/msg/Header"))
    return path


def test_rosbag_import_orders_joints_by_name(tmp_path, rng):
    k = 40
    t_ns = 1_700_000_000 * 10**9 + np.arange(k, dtype=np.int64) * 30_303_030
    _, q, dq, tau = csv_data(rng, k=k)
    order = list(rng.permutation(N))
    assert order != list(range(N))
    bag = write_bag(tmp_path / "bag", t_ns, q, dq, tau, order)
    out = import_log(bag, tmp_path / "rec", make_meta(), topic="/lbr/joint_states")
    rec = Recording.load(out)
    np.testing.assert_allclose(rec.t, (t_ns - t_ns[0]) * 1e-9, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rec.q, q)
    np.testing.assert_array_equal(rec.dq, dq)
    np.testing.assert_array_equal(rec.tau_ext, tau)
    info = rec.meta.extra["import"]
    assert info["t0_ns"] == int(t_ns[0]) and info["topic"] == "/lbr/joint_states" and info["velocities"] == "message"
    assert abs(info["measured_rate_hz"] - 33.0) < 0.01
    # a .db3 file inside the bag directory dispatches to the same importer
    db3 = next(bag.glob("*.db3"))
    rec2 = Recording.load(import_log(db3, tmp_path / "rec2", make_meta(), topic="/lbr/joint_states"))
    np.testing.assert_array_equal(rec2.q, q)


def test_rosbag_import_finite_differences_and_errors(tmp_path, rng):
    k = 10
    t_ns = np.arange(1, k + 1, dtype=np.int64) * 30_000_000
    _, q, dq, tau = csv_data(rng, k=k)
    bag = write_bag(tmp_path / "bag", t_ns, q, dq, tau, list(range(N))[::-1], extra_joint=False, with_velocity=False)
    rec = Recording.load(import_rosbag(bag, tmp_path / "rec", make_meta(), topic="/lbr/joint_states"))
    np.testing.assert_allclose(rec.dq, finite_difference_velocity(rec.t, q), rtol=1e-12, atol=1e-9)
    with pytest.raises(RecordingError, match=r"no topic '/joint_states' in the bag; its topics: /lbr/joint_states"):
        import_rosbag(bag, tmp_path / "r3", make_meta())
    with pytest.raises(RecordingError, match="expected sensor_msgs/msg/JointState"):
        import_rosbag(bag, tmp_path / "r3", make_meta(), topic="/other")
    names = ("iiwa_joint_1", "iiwa_joint_2", "iiwa_joint_X", *JOINTS[3:])
    meta = make_meta(robot=RobotInfo(name="kuka_iiwa14", n_joints=N, joint_names=names))
    with pytest.raises(RecordingError, match=r"message 0: no joint 'iiwa_joint_X'"):
        import_rosbag(bag, tmp_path / "r3", meta, topic="/lbr/joint_states")
    with pytest.raises(ConfigError, match="effort_is"):
        import_rosbag(bag, tmp_path / "r3", make_meta(), topic="/lbr/joint_states", effort_is="measured")
    assert not (tmp_path / "r3").exists()


def test_recording_without_frame_column_has_images_only_where_there_are_detections(recorded):
    d, ms = recorded
    path = d / "measurements.parquet"
    table = pq.read_table(path)
    pq.write_table(table.drop(["frame_t"]), path)
    rec = Recording.load(d)
    assert np.array_equal(np.isfinite(rec.frame_t), rec.det_present)
    assert all((m.frame_t is not None) == bool(m.detections) for m in rec.measurements)
