"""The recording format (version 1): a run written to disk, to be replayed offline.

A recording is a directory::

    <name>/
      meta.json               what was run: robot, parts, grasp, rates, noise, seed
      measurements.parquet    what the estimator may see: t, q, dq, tau_ext, one camera blob
      ground_truth.parquet    optional, evaluation only: true H_BC, H_BD, contact force
      commands.parquet        optional: the impedance targets that were commanded

The estimator reads only `measurements.parquet` (through `Recording.measurements`
or `ReplayRobot`); ground truth sits in its own table so that it cannot leak into
an estimate by accident. `docs/recording-format.md` documents every column and
field.

Writing is atomic: `RecordingWriter.close()` writes into a temporary sibling
directory and renames it into place only when everything has been written, so a
crash leaves either no recording or the previous one, never half of one.
"""

from __future__ import annotations

import copy
import ctypes
import ctypes.util
import dataclasses
import json
import math
import os
import re
import secrets
import shutil
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from flexasm.errors import ConfigError, RecordingError
from flexasm.robot.interface import CameraDetection, ImpedanceCommand, Measurement, Oscillation

FORMAT = "flexasm-recording"
VERSION = 1  # the newest version this module reads and the one it writes

META_FILE = "meta.json"
MEASUREMENTS_FILE = "measurements.parquet"
GROUND_TRUTH_FILE = "ground_truth.parquet"
COMMANDS_FILE = "commands.parquet"

PART_ROLES = ("held", "environment")  # D and C of the dissertation; both required


# --------------------------------------------------------------------------- meta.json


class _Invalid(Exception):
    """A meta field is wrong; turned into a RecordingError naming the file."""

    def __init__(self, field_name: str, problem: str):
        self.field_name = field_name
        self.problem = problem
        super().__init__(f"{field_name}: {problem}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _number(x, name: str, *, positive=False, nonnegative=False, nullable=False) -> float | None:
    if x is None and nullable:
        return None
    if not _is_number(x):
        raise _Invalid(name, f"expected a number{' or null' if nullable else ''}, got {type(x).__name__} {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise _Invalid(name, f"must be finite, got {x!r}")
    if positive and x <= 0:
        raise _Invalid(name, f"must be > 0, got {x!r}")
    if nonnegative and x < 0:
        raise _Invalid(name, f"must be >= 0, got {x!r}")
    return x


def _string(x, name: str, *, nullable=False) -> str | None:
    if x is None and nullable:
        return None
    if not isinstance(x, str):
        raise _Invalid(name, f"expected a string{' or null' if nullable else ''}, got {type(x).__name__} {x!r}")
    return x


def _rigid(H, name: str) -> np.ndarray:
    """A 4x4 rigid transformation as a read-only float array, or _Invalid."""
    try:
        A = np.array(H, dtype=float)
    except (TypeError, ValueError):
        raise _Invalid(name, "expected a 4x4 matrix of numbers (nested list)") from None
    if A.shape != (4, 4):
        raise _Invalid(name, f"expected a 4x4 matrix, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise _Invalid(name, "contains non-finite values")
    R = A[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise _Invalid(name, "rotation part is not a rotation matrix (R R^T != I or det R < 0)")
    if not np.allclose(A[3], (0.0, 0.0, 0.0, 1.0), atol=1e-12):
        raise _Invalid(name, f"last row must be [0, 0, 0, 1], got {A[3].tolist()}")
    A.setflags(write=False)
    return A


def _json_safe(x, name: str):
    try:
        json.dumps(x, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise _Invalid(name, f"is not JSON-serialisable without NaN/inf ({exc})") from None
    return copy.deepcopy(x)


@dataclass(frozen=True)
class RobotInfo:
    """The arm a recording was made with (meta.json `robot`)."""

    name: str  # e.g. "kuka_iiwa14"
    n_joints: int
    joint_names: tuple[str, ...]  # length n_joints; column q_i belongs to joint_names[i]
    model_file: str | None = None  # kinematic model (MJCF/URDF) the run used; null if unknown

    def __post_init__(self):
        _raise_as_meta_error(self._check)

    def _check(self):
        _string(self.name, "robot.name")
        if not isinstance(self.n_joints, (int, np.integer)) or isinstance(self.n_joints, bool) or self.n_joints < 1:
            raise _Invalid("robot.n_joints", f"expected an integer >= 1, got {self.n_joints!r}")
        object.__setattr__(self, "n_joints", int(self.n_joints))
        if isinstance(self.joint_names, str) or not isinstance(self.joint_names, Sequence):
            raise _Invalid("robot.joint_names", f"expected a list of strings, got {self.joint_names!r}")
        names = tuple(self.joint_names)
        for i, n in enumerate(names):
            _string(n, f"robot.joint_names[{i}]")
        if len(names) != self.n_joints:
            raise _Invalid("robot.joint_names", f"has {len(names)} names but robot.n_joints is {self.n_joints}")
        if len(set(names)) != len(names):
            raise _Invalid("robot.joint_names", f"names are not unique: {list(names)}")
        object.__setattr__(self, "joint_names", names)
        _string(self.model_file, "robot.model_file", nullable=True)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "n_joints": self.n_joints,
            "joint_names": list(self.joint_names),
            "model_file": self.model_file,
        }


@dataclass(frozen=True)
class PartInfo:
    """One part of the run (meta.json `parts.<role>`): a mesh file or a generator."""

    name: str
    mesh_file: str | None = None  # path of the mesh the run used
    generator: str | dict | None = None  # parametric part: a name or {"kind": ..., params}
    mesh_sha256: str | None = None  # hex digest of the mesh (file or generated); null if unknown

    def __post_init__(self):
        _raise_as_meta_error(lambda: self._check("part"))

    def _check(self, where: str):
        _string(self.name, f"{where}.name")
        _string(self.mesh_file, f"{where}.mesh_file", nullable=True)
        if self.generator is not None and not isinstance(self.generator, (str, dict)):
            raise _Invalid(f"{where}.generator", f"expected a string, an object or null, got {self.generator!r}")
        if isinstance(self.generator, dict):
            object.__setattr__(self, "generator", _json_safe(self.generator, f"{where}.generator"))
        if self.mesh_file is None and self.generator is None:
            raise _Invalid(f"{where}", "needs mesh_file or generator")
        _string(self.mesh_sha256, f"{where}.mesh_sha256", nullable=True)
        if self.mesh_sha256 is not None and not re.fullmatch(r"[0-9a-f]{64}", self.mesh_sha256):
            raise _Invalid(f"{where}.mesh_sha256", f"expected 64 lowercase hex digits, got {self.mesh_sha256!r}")

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "mesh_file": self.mesh_file,
            "generator": copy.deepcopy(self.generator),
            "mesh_sha256": self.mesh_sha256,
        }


@dataclass(frozen=True)
class Rates:
    """Sample rates of the run (meta.json `rates`), Hz."""

    measurement_hz: float = 33.0  # Publication 2: q and tau at 33 Hz
    control_hz: float | None = 1000.0  # impedance controller; null if unknown (real logs)
    command_hz: float | None = None  # how often a new target was commanded; null if unknown

    def __post_init__(self):
        _raise_as_meta_error(self._check)

    def _check(self):
        object.__setattr__(self, "measurement_hz", _number(self.measurement_hz, "rates.measurement_hz", positive=True))
        object.__setattr__(self, "control_hz", _number(self.control_hz, "rates.control_hz", positive=True, nullable=True))
        object.__setattr__(self, "command_hz", _number(self.command_hz, "rates.command_hz", positive=True, nullable=True))

    def to_dict(self) -> dict:
        return {"measurement_hz": self.measurement_hz, "control_hz": self.control_hz, "command_hz": self.command_hz}


@dataclass(frozen=True)
class Noise:
    """The torque sensor model the run used (meta.json `noise`); nulls where unknown."""

    tau_sigma: float | None = None  # Nm, standard deviation of the white noise on tau_ext
    tau_bias: tuple[float, ...] | None = None  # Nm, per joint, constant bias on tau_ext
    lowpass_hz: float | None = None  # Hz, cut-off of the first-order filter on tau_ext

    def __post_init__(self):
        _raise_as_meta_error(self._check)

    def _check(self):
        object.__setattr__(self, "tau_sigma", _number(self.tau_sigma, "noise.tau_sigma", nonnegative=True, nullable=True))
        object.__setattr__(self, "lowpass_hz", _number(self.lowpass_hz, "noise.lowpass_hz", positive=True, nullable=True))
        if self.tau_bias is not None:
            if isinstance(self.tau_bias, str) or not isinstance(self.tau_bias, (Sequence, np.ndarray)):
                raise _Invalid("noise.tau_bias", f"expected a list of numbers or null, got {self.tau_bias!r}")
            bias = tuple(_number(b, f"noise.tau_bias[{i}]") for i, b in enumerate(self.tau_bias))
            object.__setattr__(self, "tau_bias", bias)

    def to_dict(self) -> dict:
        return {
            "tau_sigma": self.tau_sigma,
            "tau_bias": None if self.tau_bias is None else list(self.tau_bias),
            "lowpass_hz": self.lowpass_hz,
        }


def _now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _raise_as_meta_error(check, path: str | os.PathLike = META_FILE):
    try:
        check()
    except _Invalid as exc:
        raise RecordingError(path, f"field {exc.field_name}: {exc.problem}") from None


@dataclass(frozen=True, eq=False)
class RecordingMeta:
    """The `meta.json` sidecar of a recording (format version 1).

    Validated on construction: a wrong field raises `RecordingError` naming
    `meta.json` and the field. `robot`, `parts.<role>`, `rates` and `noise`
    may be given as plain dicts (keys as in meta.json; optional keys default). `H_AD` and `H_BCbar` are stored as read-only
    (4, 4) arrays and must be rigid transformations.
    """

    scenario: str  # scenario name, or a free description for imported real logs
    robot: RobotInfo  # or a dict with the same keys (converted)
    parts: Mapping[str, PartInfo]  # roles "held" (D) and "environment" (C), more allowed; values may be dicts
    H_AD: np.ndarray  # (4, 4) grasp: held part D in the flange A
    H_BCbar: np.ndarray  # (4, 4) nominal pose of the environment part in the base B
    rates: Rates = field(default_factory=Rates)  # or a dict
    noise: Noise = field(default_factory=Noise)  # or a dict
    seed: int | None = None  # seed of the run's numpy Generator; null for real logs
    extra: dict = field(default_factory=dict)  # free, JSON-serialisable
    created: str = field(default_factory=_now_iso)  # ISO 8601 time the recording was made
    format: str = FORMAT
    version: int = VERSION

    def __post_init__(self):
        _raise_as_meta_error(self._check)

    def _check(self):
        if self.format != FORMAT:
            raise _Invalid("format", f"expected {FORMAT!r}, got {self.format!r}")
        _check_version(self.version)
        _string(self.scenario, "scenario")
        _string(self.created, "created")
        try:
            datetime.fromisoformat(self.created)
        except ValueError:
            raise _Invalid("created", f"not an ISO 8601 time: {self.created!r}") from None
        # nested parts may be given as the dataclasses or as plain dicts (as in meta.json)
        for name, cls_, conv in (("robot", RobotInfo, _robot_from), ("rates", Rates, _rates_from), ("noise", Noise, _noise_from)):
            v = getattr(self, name)
            if isinstance(v, Mapping):
                object.__setattr__(self, name, conv(v, strict=False))
            elif not isinstance(v, cls_):
                raise _Invalid(name, f"expected a {cls_.__name__} or a dict, got {type(v).__name__}")
        if not isinstance(self.parts, Mapping):
            raise _Invalid("parts", f"expected a mapping role -> PartInfo or dict, got {type(self.parts).__name__}")
        parts = _parts_from(self.parts, strict=False)
        for role, p in parts.items():
            p._check(f"parts.{role}")
        object.__setattr__(self, "parts", parts)
        object.__setattr__(self, "H_AD", _rigid(self.H_AD, "H_AD"))
        object.__setattr__(self, "H_BCbar", _rigid(self.H_BCbar, "H_BCbar"))
        if self.noise.tau_bias is not None and len(self.noise.tau_bias) != self.robot.n_joints:
            raise _Invalid(
                "noise.tau_bias", f"has {len(self.noise.tau_bias)} values but robot.n_joints is {self.robot.n_joints}"
            )
        if self.seed is not None and (not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool)):
            raise _Invalid("seed", f"expected an integer or null, got {self.seed!r}")
        if self.seed is not None:
            object.__setattr__(self, "seed", int(self.seed))
        if not isinstance(self.extra, dict):
            raise _Invalid("extra", f"expected an object, got {type(self.extra).__name__}")
        object.__setattr__(self, "extra", _json_safe(self.extra, "extra"))

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    def to_dict(self) -> dict:
        return {
            "format": self.format,
            "version": self.version,
            "created": self.created,
            "scenario": self.scenario,
            "robot": self.robot.to_dict(),
            "parts": {role: p.to_dict() for role, p in self.parts.items()},
            "H_AD": self.H_AD.tolist(),
            "H_BCbar": self.H_BCbar.tolist(),
            "rates": self.rates.to_dict(),
            "noise": self.noise.to_dict(),
            "seed": self.seed,
            "extra": copy.deepcopy(self.extra),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_dict(cls, d: Any, path: str | os.PathLike = META_FILE) -> RecordingMeta:
        """Parse a meta dict; every problem is a RecordingError naming `path` and the field."""
        result: list[RecordingMeta] = []
        _raise_as_meta_error(lambda: result.append(cls._parse(d)), path)
        return result[0]

    @classmethod
    def from_json(cls, text: str, path: str | os.PathLike = META_FILE) -> RecordingMeta:
        try:
            d = json.loads(text, parse_constant=_reject_constant)
        except ValueError as exc:
            raise RecordingError(path, f"not valid JSON ({exc})") from None
        return cls.from_dict(d, path)

    @classmethod
    def _parse(cls, d: Any) -> RecordingMeta:
        if not isinstance(d, dict):
            raise _Invalid("(top level)", f"expected a JSON object, got {type(d).__name__}")
        # format and version first: a newer file must be refused with that reason,
        # not with a complaint about a field it renamed.
        fmt = _get(d, "format", "")
        if fmt != FORMAT:
            raise _Invalid("format", f"expected {FORMAT!r}, got {fmt!r}; this is not a flexasm recording")
        _check_version(_get(d, "version", ""))
        return _construct(
            cls,
            "",
            format=d["format"],
            version=d["version"],
            created=_get(d, "created", ""),
            scenario=_get(d, "scenario", ""),
            robot=_robot_from(_get(d, "robot", "", dict), strict=True),
            parts=_parts_from(_get(d, "parts", "", dict), strict=True),
            H_AD=_get(d, "H_AD", ""),
            H_BCbar=_get(d, "H_BCbar", ""),
            rates=_rates_from(_get(d, "rates", "", dict), strict=True),
            noise=_noise_from(_get(d, "noise", "", dict), strict=True),
            seed=_get(d, "seed", ""),
            extra=_get(d, "extra", "", dict),
        )

    def replace(self, **changes) -> RecordingMeta:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def __eq__(self, other) -> bool:
        if not isinstance(other, RecordingMeta):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # mutable `extra`


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed")


_MISSING = object()


def _get(d: dict, key: str, prefix: str, typ: type | None = None):
    v = d.get(key, _MISSING)
    if v is _MISSING:
        raise _Invalid(prefix + key, "missing")
    if typ is not None and not isinstance(v, typ):
        raise _Invalid(prefix + key, f"expected a JSON {'object' if typ is dict else typ.__name__}, got {v!r}")
    return v


def _field(d: Mapping, key: str, prefix: str, strict: bool, default=None):
    """d[key]; a missing key is an error in meta.json (strict), the default in code."""
    if strict or key not in d:
        if strict:
            return _get(d, key, prefix)
        return default
    return d[key]


def _robot_from(d: Mapping, strict: bool) -> RobotInfo:
    return _construct(
        RobotInfo,
        "robot",
        name=_get(d, "name", "robot."),
        n_joints=_get(d, "n_joints", "robot."),
        joint_names=_get(d, "joint_names", "robot."),
        model_file=_field(d, "model_file", "robot.", strict),
    )


def _parts_from(d: Mapping, strict: bool) -> dict[str, PartInfo]:
    for role in PART_ROLES:
        if role not in d:
            raise _Invalid(f"parts.{role}", "missing")
    parts = {}
    for role, p in d.items():
        if isinstance(p, PartInfo):
            parts[role] = p
            continue
        if not isinstance(p, Mapping):
            raise _Invalid(f"parts.{role}", f"expected an object, got {p!r}")
        where = f"parts.{role}"
        parts[role] = _construct(
            PartInfo,
            where,
            name=_get(p, "name", where + "."),
            mesh_file=p.get("mesh_file"),
            generator=p.get("generator"),
            mesh_sha256=_field(p, "mesh_sha256", where + ".", strict),
        )
    return parts


def _rates_from(d: Mapping, strict: bool) -> Rates:
    return _construct(
        Rates,
        "rates",
        measurement_hz=_get(d, "measurement_hz", "rates."),
        control_hz=_field(d, "control_hz", "rates.", strict),
        command_hz=_field(d, "command_hz", "rates.", strict),
    )


def _noise_from(d: Mapping, strict: bool) -> Noise:
    return _construct(
        Noise,
        "noise",
        tau_sigma=_field(d, "tau_sigma", "noise.", strict),
        tau_bias=_field(d, "tau_bias", "noise.", strict),
        lowpass_hz=_field(d, "lowpass_hz", "noise.", strict),
    )


def _construct(cls, where: str, **kwargs):
    """Build a nested meta dataclass for from_dict, raising _Invalid with the full field path.

    (The public constructors raise RecordingError naming a generic meta.json;
    from_dict must name the actual file, and a part must be named by its role.)
    """
    obj = object.__new__(cls)
    for k, v in kwargs.items():
        object.__setattr__(obj, k, v)
    if cls is PartInfo:
        obj._check(where)
    else:
        obj._check()
    return obj


def _check_version(version) -> None:
    if not isinstance(version, int) or isinstance(version, bool):
        raise _Invalid("version", f"expected an integer, got {version!r}")
    if version > VERSION:
        raise _Invalid(
            "version",
            f"recording format version {version} is newer than this flexasm reads "
            f"(up to version {VERSION}); upgrade flexasm to read it",
        )
    if version < 1:
        raise _Invalid("version", f"unknown recording format version {version}")


# --------------------------------------------------------------------------- columns


def _joint_columns(prefix: str, n: int) -> list[str]:
    return [f"{prefix}_{i}" for i in range(n)]


def _pose_columns(name: str) -> list[str]:
    return [f"{name}_{i}{j}" for i in range(4) for j in range(4)]  # row-major


STIFFNESS_COLUMNS = [f"stiffness_{i}" for i in range(6)]
OSC_AMPLITUDE_COLUMNS = [f"osc_amplitude_{i}" for i in range(6)]
OSC_FREQUENCY_COLUMNS = [f"osc_frequency_{i}" for i in range(6)]
GT_STANDARD = {"t", "contact_force", *_pose_columns("H_BC"), *_pose_columns("H_BD")}


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------- writer


def _renameat2_exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE)
    return rc == 0


def _make_sibling(d: Path, what: str) -> Path:
    """A new hidden directory beside `d` (os.mkdir, so the umask applies as for `d` itself)."""
    for _ in range(100):
        p = d.parent / f".{d.name}.{what}-{secrets.token_hex(4)}"
        try:
            os.mkdir(p)
            return p
        except FileExistsError:
            continue
    raise RecordingError(d, "cannot create a temporary directory beside it")


class RecordingWriter:
    """Collects a run and writes it as a recording directory on `close()`.

    Nothing touches `directory` before `close()`: the tables are buffered in
    memory, then written into a temporary sibling directory that is renamed into
    place only when all files are complete. An existing non-empty directory is
    refused unless `overwrite=True`, and even then only if it is a flexasm
    recording (has a meta.json); it is then replaced in one step.

    As a context manager: `close()` on a normal exit; on an exception nothing
    is written (and the exception propagates).
    """

    def __init__(self, directory: str | os.PathLike, meta: RecordingMeta, *, overwrite: bool = False):
        if not isinstance(meta, RecordingMeta):
            raise TypeError(f"meta must be a RecordingMeta, got {type(meta).__name__}")
        self.directory = Path(directory)
        self.meta = meta
        self.overwrite = bool(overwrite)
        self._n = meta.n_joints
        self._closed = False
        self._check_target()  # fail before a long run, not after it
        # measurements: single rows buffered, flushed into blocks by add_measurements
        self._rows: list[tuple] = []
        self._blocks: list[dict[str, np.ndarray]] = []
        self._last_t = -math.inf
        self._n_meas = 0
        self._gt_rows: list[list[float]] = []
        self._gt_extra: tuple[str, ...] | None = None
        self._gt_last_t = -math.inf
        self._cmd_rows: list[list[float]] = []
        self._cmd_last_t = -math.inf

    # -- adding ------------------------------------------------------------------

    def _check_open(self):
        if self._closed:
            raise RecordingError(self.directory, "writer is already closed")

    def _check_time(self, t, last: float, what: str, strict: bool) -> float:
        if not _is_number(t) or not math.isfinite(float(t)):
            raise RecordingError(self.directory, f"{what}: time t must be a finite number, got {t!r}")
        t = float(t)
        if t < last or (strict and t == last):
            raise RecordingError(
                self.directory, f"{what}: time t={t!r} is not {'after' if strict else 'at or after'} the previous t={last!r}"
            )
        return t

    def _joint_vector(self, x, name: str, t: float) -> np.ndarray:
        a = np.asarray(x, dtype=float)
        if a.shape != (self._n,):
            raise RecordingError(
                self.directory, f"measurement at t={t!r}: {name} has shape {a.shape}, meta robot.n_joints is {self._n}"
            )
        return a

    def add_measurement(self, m: Measurement) -> None:
        """Append one measurement (times strictly increasing; at most one detection)."""
        self._check_open()
        if not isinstance(m, Measurement):
            raise TypeError(f"expected a Measurement, got {type(m).__name__}")
        t = self._check_time(m.t, self._last_t, "measurement", strict=True)
        q = self._joint_vector(m.q, "q", t)
        dq = self._joint_vector(m.dq, "dq", t)
        tau = self._joint_vector(m.tau_ext, "tau_ext", t)
        if len(m.detections) > 1:
            raise RecordingError(
                self.directory,
                f"measurement at t={t!r} has {len(m.detections)} camera detections; "
                "format version 1 stores at most one per measurement",
            )
        if m.detections:
            d = m.detections[0]
            det = (float(d.t), float(d.u), float(d.v), bool(d.fallback), str(d.label))
            if not all(math.isfinite(x) for x in det[:3]):
                raise RecordingError(self.directory, f"measurement at t={t!r}: camera detection has non-finite t/u/v")
        else:
            det = (math.nan, math.nan, math.nan, False, None)
        frame_t = math.nan if m.frame_t is None else float(m.frame_t)
        if m.frame_t is not None and not math.isfinite(frame_t):
            raise RecordingError(self.directory, f"measurement at t={t!r}: frame_t {m.frame_t!r} is not finite")
        self._rows.append((t, q, dq, tau, det, frame_t))
        self._last_t = t
        self._n_meas += 1

    def add_measurements(self, t, q, dq, tau_ext) -> None:
        """Append many measurements without camera detections at once.

        `t` (K,) strictly increasing, `q`, `dq`, `tau_ext` (K, n). The bulk path for
        log importers; NaN inside q/dq/tau_ext is kept (the estimator skips those rows).
        """
        self._check_open()
        t = np.asarray(t, dtype=float).reshape(-1)
        K = t.shape[0]
        arrays = {}
        for name, x in (("q", q), ("dq", dq), ("tau_ext", tau_ext)):
            a = np.asarray(x, dtype=float)
            if a.shape != (K, self._n):
                raise RecordingError(
                    self.directory, f"add_measurements: {name} has shape {a.shape}, expected ({K}, {self._n})"
                )
            arrays[name] = a.copy()
        if K == 0:
            return
        if not np.all(np.isfinite(t)):
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            raise RecordingError(self.directory, f"add_measurements: t[{i}] = {t[i]!r} is not finite")
        dt = np.diff(np.concatenate(([self._last_t], t)))
        if np.any(dt <= 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            prev = self._last_t if i == 0 else t[i - 1]
            raise RecordingError(
                self.directory, f"add_measurements: t[{i}] = {t[i]!r} is not after the previous t={prev!r}"
            )
        self._flush_rows()
        self._blocks.append(
            {
                "t": t.copy(),
                **arrays,
                "det_t": np.full(K, np.nan),
                "det_u": np.full(K, np.nan),
                "det_v": np.full(K, np.nan),
                "det_fallback": np.zeros(K, dtype=bool),
                "det_label": np.full(K, None, dtype=object),
                "frame_t": np.full(K, np.nan),
            }
        )
        self._last_t = float(t[-1])
        self._n_meas += K

    def _flush_rows(self):
        if not self._rows:
            return
        rows = self._rows
        dets = [r[4] for r in rows]
        self._blocks.append(
            {
                "t": np.array([r[0] for r in rows], dtype=float),
                "q": np.stack([r[1] for r in rows]),
                "dq": np.stack([r[2] for r in rows]),
                "tau_ext": np.stack([r[3] for r in rows]),
                "det_t": np.array([d[0] for d in dets], dtype=float),
                "det_u": np.array([d[1] for d in dets], dtype=float),
                "det_v": np.array([d[2] for d in dets], dtype=float),
                "det_fallback": np.array([d[3] for d in dets], dtype=bool),
                "det_label": np.array([d[4] for d in dets], dtype=object),
                "frame_t": np.array([r[5] for r in rows], dtype=float),
            }
        )
        self._rows = []

    def add_ground_truth(self, t: float, H_BC, H_BD, contact_force: float, **extra: float) -> None:
        """Append one ground-truth row: true pose of C and of D in B, contact force (N).

        `extra` adds float columns by name; the first call fixes their names.
        """
        self._check_open()
        t = self._check_time(t, self._gt_last_t, "ground truth", strict=False)
        row = [t]
        for name, H in (("H_BC", H_BC), ("H_BD", H_BD)):
            A = np.asarray(H, dtype=float)
            if A.shape != (4, 4):
                raise RecordingError(self.directory, f"ground truth at t={t!r}: {name} has shape {A.shape}, expected (4, 4)")
            row.extend(A.reshape(16).tolist())
        if not _is_number(contact_force):
            raise RecordingError(self.directory, f"ground truth at t={t!r}: contact_force must be a number, got {contact_force!r}")
        row.append(float(contact_force))
        names = tuple(extra)
        if self._gt_extra is None:
            clash = set(names) & GT_STANDARD
            if clash:
                raise RecordingError(self.directory, f"ground truth: extra column {sorted(clash)[0]!r} clashes with a standard column")
            self._gt_extra = names
        elif names != self._gt_extra:
            raise RecordingError(
                self.directory,
                f"ground truth at t={t!r}: extra columns {list(names)} differ from the first row's {list(self._gt_extra)}",
            )
        for k, v in extra.items():
            if not _is_number(v):
                raise RecordingError(self.directory, f"ground truth at t={t!r}: extra column {k} must be a number, got {v!r}")
            row.append(float(v))
        self._gt_rows.append(row)
        self._gt_last_t = t

    def add_command(self, t: float, cmd: ImpedanceCommand) -> None:
        """Append one commanded impedance target, at time `t` (s)."""
        self._check_open()
        if not isinstance(cmd, ImpedanceCommand):
            raise TypeError(f"expected an ImpedanceCommand, got {type(cmd).__name__}")
        t = self._check_time(t, self._cmd_last_t, "command", strict=False)
        row = [t, *np.asarray(cmd.H_BD, dtype=float).reshape(16).tolist()]
        row += [float(k) for k in cmd.stiffness]
        row.append(float(cmd.damping_ratio))
        row += [float(a) for a in cmd.oscillation.amplitude] + [float(f) for f in cmd.oscillation.frequency]
        row += [float(cmd.max_linear_velocity), float(cmd.max_angular_velocity)]
        self._cmd_rows.append(row)
        self._cmd_last_t = t

    @property
    def n_measurements(self) -> int:
        return self._n_meas

    # -- writing -----------------------------------------------------------------

    def _check_target(self):
        d = self.directory
        if d.exists() and not d.is_dir():
            raise RecordingError(d, "exists and is not a directory; refusing to replace it")
        if d.is_dir() and any(d.iterdir()):
            if not self.overwrite:
                raise RecordingError(d, "directory exists and is not empty; pass overwrite=True to replace it")
            if not (d / META_FILE).is_file():
                raise RecordingError(
                    d, f"directory is not a flexasm recording (no {META_FILE}); refusing to replace it even with overwrite=True"
                )

    def _measurement_table(self) -> pa.Table:
        self._flush_rows()
        cat = {k: np.concatenate([b[k] for b in self._blocks]) for k in self._blocks[0]}
        cols: dict[str, pa.Array] = {"t": pa.array(cat["t"], pa.float64())}
        for prefix in ("q", "dq", "tau_ext"):
            for i, name in enumerate(_joint_columns(prefix, self._n)):
                cols[name] = pa.array(cat[prefix][:, i], pa.float64())
        cols["det_u"] = pa.array(cat["det_u"], pa.float64())
        cols["det_v"] = pa.array(cat["det_v"], pa.float64())
        cols["det_fallback"] = pa.array(cat["det_fallback"], pa.bool_())
        cols["det_t"] = pa.array(cat["det_t"], pa.float64())
        cols["det_label"] = pa.array(list(cat["det_label"]), pa.string())
        cols["frame_t"] = pa.array(cat["frame_t"], pa.float64())
        return pa.table(cols)

    def _ground_truth_table(self) -> pa.Table:
        names = ["t", *_pose_columns("H_BC"), *_pose_columns("H_BD"), "contact_force", *(self._gt_extra or ())]
        data = np.array(self._gt_rows, dtype=float).reshape(len(self._gt_rows), len(names))
        return pa.table({n: pa.array(data[:, i], pa.float64()) for i, n in enumerate(names)})

    def _commands_table(self) -> pa.Table:
        names = [
            "t",
            *_pose_columns("H_BD"),
            *STIFFNESS_COLUMNS,
            "damping_ratio",
            *OSC_AMPLITUDE_COLUMNS,
            *OSC_FREQUENCY_COLUMNS,
            "max_linear_velocity",
            "max_angular_velocity",
        ]
        data = np.array(self._cmd_rows, dtype=float).reshape(len(self._cmd_rows), len(names))
        return pa.table({n: pa.array(data[:, i], pa.float64()) for i, n in enumerate(names)})

    def close(self) -> Path:
        """Write the recording and move it into place; returns its directory."""
        self._check_open()
        if self._n_meas == 0:
            self.abort()
            raise RecordingError(self.directory, "no measurements were added; nothing written")
        self._check_target()
        parent = self.directory.parent
        parent.mkdir(parents=True, exist_ok=True)
        tmp = _make_sibling(self.directory, "partial")
        try:
            pq.write_table(self._measurement_table(), tmp / MEASUREMENTS_FILE)
            if self._gt_rows:
                pq.write_table(self._ground_truth_table(), tmp / GROUND_TRUTH_FILE)
            if self._cmd_rows:
                pq.write_table(self._commands_table(), tmp / COMMANDS_FILE)
            with open(tmp / META_FILE, "w", encoding="utf-8") as f:
                f.write(self.meta.to_json())
                f.flush()
                os.fsync(f.fileno())
            self._move_into_place(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        finally:
            self._release()
        return self.directory

    def _move_into_place(self, tmp: Path):
        d = self.directory
        if not d.exists():
            os.rename(tmp, d)
            return
        if not any(d.iterdir()):
            os.rename(tmp, d)  # rename(2) replaces an empty directory
            return
        # overwrite=True on a recording (checked by _check_target)
        if _renameat2_exchange(tmp, d):
            shutil.rmtree(tmp)  # tmp now holds the old recording
            return
        old = _make_sibling(d, "old")
        os.rename(d, old / d.name)
        os.rename(tmp, d)
        shutil.rmtree(old)

    def _release(self):
        self._closed = True
        self._rows, self._blocks, self._gt_rows, self._cmd_rows = [], [], [], []

    def abort(self) -> None:
        """Discard everything; nothing is written."""
        self._release()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.close()


# --------------------------------------------------------------------------- reader


class MeasurementSequence(Sequence):
    """The measurements of a recording as a read-only sequence, built on access."""

    def __init__(self, rec: Recording):
        self._rec = rec

    def __len__(self) -> int:
        return self._rec.t.shape[0]

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self._make(k) for k in range(*i.indices(len(self)))]
        k = int(i)
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError(f"measurement index {i} out of range for {len(self)} measurements")
        return self._make(k)

    def __iter__(self) -> Iterator[Measurement]:
        for k in range(len(self)):
            yield self._make(k)

    def _make(self, k: int) -> Measurement:
        r = self._rec
        dets: tuple[CameraDetection, ...] = ()
        if r.det_present[k]:
            dets = (
                CameraDetection(
                    t=float(r.det_t[k]),
                    u=float(r.det_u[k]),
                    v=float(r.det_v[k]),
                    label=str(r.det_label[k]),
                    fallback=bool(r.det_fallback[k]),
                ),
            )
        frame_t = float(r.frame_t[k]) if np.isfinite(r.frame_t[k]) else None
        return Measurement(t=float(r.t[k]), q=r.q[k], dq=r.dq[k], tau_ext=r.tau_ext[k], detections=dets,
                           frame_t=frame_t)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _read_parquet(path: Path) -> pa.Table:
    if not path.is_file():
        raise RecordingError(path, "missing")
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise RecordingError(path, f"unreadable parquet file ({_one_line(exc)})") from None


def _float_column(table: pa.Table, name: str, path: Path) -> np.ndarray:
    if name not in table.column_names:
        raise RecordingError(path, f"missing column {name}")
    col = table.column(name)
    if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
        raise RecordingError(path, f"column {name} has type {col.type}, expected float64")
    return col.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(float, copy=True)


def _check_time_column(t: np.ndarray, path: Path, *, strict: bool) -> None:
    bad = ~np.isfinite(t)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise RecordingError(path, f"column t: row {i} is not finite ({t[i]!r})")
    dt = np.diff(t)
    wrong = dt <= 0 if strict else dt < 0
    if np.any(wrong):
        i = int(np.flatnonzero(wrong)[0]) + 1
        raise RecordingError(
            path, f"column t: time not {'strictly increasing' if strict else 'monotonic'} at row {i} (t={t[i]!r} after {t[i - 1]!r})"
        )


_JOINT_COL = re.compile(r"^(q|dq|tau_ext)_(\d+)$")


@dataclass(frozen=True, eq=False)
class Recording:
    """A loaded recording. Arrays are read-only.

    `t` (K,), `q`, `dq`, `tau_ext` (K, n); `det_*` (K,) with `det_present`
    true where a camera blob was seen; `measurements` the same rows as
    `Measurement`s. `ground_truth` (evaluation only) is None or a dict with
    `t` (G,), `H_BC`, `H_BD` (G, 4, 4), `contact_force` (G,) and any extra columns.
    `commands` is None or a list of `(t, ImpedanceCommand)`. `n_nonfinite` counts
    measurement rows with a NaN/inf in q, dq or tau_ext.
    """

    path: Path
    meta: RecordingMeta
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau_ext: np.ndarray
    det_t: np.ndarray
    det_u: np.ndarray
    det_v: np.ndarray
    det_fallback: np.ndarray
    det_label: np.ndarray
    det_present: np.ndarray  # (K,) bool, a camera blob in this row
    frame_t: np.ndarray  # (K,) s, time of the camera image evaluated with the row (found or not); NaN: none
    ground_truth: dict[str, np.ndarray] | None
    commands: list[tuple[float, ImpedanceCommand]] | None
    n_nonfinite: int

    @property
    def measurements(self) -> MeasurementSequence:
        return MeasurementSequence(self)

    @property
    def n_joints(self) -> int:
        return self.meta.n_joints

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Recording:
        """Read and validate a recording directory; problems are one-line RecordingErrors."""
        d = Path(directory)
        if not d.exists():
            raise RecordingError(d, "no such recording directory")
        if not d.is_dir():
            raise RecordingError(d, "is not a directory (a recording is a directory with meta.json)")
        meta_path = d / META_FILE
        if not meta_path.is_file():
            raise RecordingError(meta_path, "missing; not a flexasm recording")
        try:
            text = meta_path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise RecordingError(meta_path, f"unreadable ({_one_line(exc)})") from None
        meta = RecordingMeta.from_json(text, meta_path)
        n = meta.n_joints

        mpath = d / MEASUREMENTS_FILE
        table = _read_parquet(mpath)
        if table.num_rows == 0:
            raise RecordingError(mpath, "has no rows")
        # joint count from the columns first: a missing joint is a count mismatch,
        # a missing single column is named.
        indices = [int(m.group(2)) for c in table.column_names if (m := _JOINT_COL.match(c))]
        n_cols = max(indices) + 1 if indices else 0
        if n_cols != n:
            raise RecordingError(
                mpath, f"columns describe {n_cols} joints (q_0..q_{n_cols - 1}) but meta.json robot.n_joints is {n}"
            )
        t = _float_column(table, "t", mpath)
        _check_time_column(t, mpath, strict=True)
        blocks = {}
        for prefix in ("q", "dq", "tau_ext"):
            blocks[prefix] = np.stack([_float_column(table, c, mpath) for c in _joint_columns(prefix, n)], axis=1)
        K = t.shape[0]
        names = table.column_names
        if ("det_u" in names) != ("det_v" in names):
            raise RecordingError(mpath, f"missing column {'det_v' if 'det_u' in names else 'det_u'}")
        if "det_u" in names:
            det_u = _float_column(table, "det_u", mpath)
            det_v = _float_column(table, "det_v", mpath)
        else:
            det_u = np.full(K, np.nan)
            det_v = np.full(K, np.nan)
        half = np.isfinite(det_u) != np.isfinite(det_v)
        if np.any(half):
            i = int(np.flatnonzero(half)[0])
            raise RecordingError(mpath, f"columns det_u/det_v: row {i} has one of u, v but not the other")
        present = np.isfinite(det_u)
        if "det_fallback" in names:
            col = table.column("det_fallback")
            if not pa.types.is_boolean(col.type):
                raise RecordingError(mpath, f"column det_fallback has type {col.type}, expected bool")
            det_fallback = col.fill_null(False).to_numpy(zero_copy_only=False).astype(bool)
        else:
            det_fallback = np.zeros(K, dtype=bool)
        if "det_t" in names:
            det_t = _float_column(table, "det_t", mpath)
            bad = present & ~np.isfinite(det_t)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise RecordingError(mpath, f"column det_t: row {i} has a detection but no finite det_t")
            det_t = np.where(present, det_t, np.nan)
        else:
            det_t = np.where(present, t, np.nan)  # detection taken at the measurement time
        if "det_label" in names:
            col = table.column("det_label")
            if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type)):
                raise RecordingError(mpath, f"column det_label has type {col.type}, expected string")
            det_label = np.array(col.fill_null("hole").to_pylist(), dtype=object)
        else:
            det_label = np.full(K, "hole", dtype=object)
        det_label[~present] = None
        # Time of the camera image evaluated with each row (NaN: none). Recordings written before the
        # column existed: an image wherever there is a detection, none known elsewhere.
        frame_t = _float_column(table, "frame_t", mpath) if "frame_t" in names else np.where(present, det_t, np.nan)

        finite = np.isfinite(blocks["q"]) & np.isfinite(blocks["dq"]) & np.isfinite(blocks["tau_ext"])
        n_nonfinite = int(np.count_nonzero(~finite.all(axis=1)))

        ground_truth = _load_ground_truth(d / GROUND_TRUTH_FILE)
        commands = _load_commands(d / COMMANDS_FILE)
        return cls(
            path=d,
            meta=meta,
            t=_frozen(t),
            q=_frozen(blocks["q"]),
            dq=_frozen(blocks["dq"]),
            tau_ext=_frozen(blocks["tau_ext"]),
            det_t=_frozen(det_t),
            det_u=_frozen(det_u),
            det_v=_frozen(det_v),
            det_fallback=_frozen(det_fallback),
            det_label=_frozen(det_label),
            det_present=_frozen(present),
            frame_t=_frozen(frame_t),
            ground_truth=ground_truth,
            commands=commands,
            n_nonfinite=n_nonfinite,
        )


def _load_ground_truth(path: Path) -> dict[str, np.ndarray] | None:
    if not path.exists():
        return None
    table = _read_parquet(path)
    t = _float_column(table, "t", path)
    _check_time_column(t, path, strict=False)
    G = t.shape[0]
    gt: dict[str, np.ndarray] = {"t": _frozen(t)}
    for name in ("H_BC", "H_BD"):
        cols = [_float_column(table, c, path) for c in _pose_columns(name)]
        gt[name] = _frozen(np.stack(cols, axis=1).reshape(G, 4, 4))
    gt["contact_force"] = _frozen(_float_column(table, "contact_force", path))
    for c in table.column_names:
        if c not in GT_STANDARD:
            gt[c] = _frozen(_float_column(table, c, path))
    return gt


def _load_commands(path: Path) -> list[tuple[float, ImpedanceCommand]] | None:
    if not path.exists():
        return None
    table = _read_parquet(path)
    t = _float_column(table, "t", path)
    _check_time_column(t, path, strict=False)
    N = t.shape[0]
    H = np.stack([_float_column(table, c, path) for c in _pose_columns("H_BD")], axis=1).reshape(N, 4, 4)
    K = np.stack([_float_column(table, c, path) for c in STIFFNESS_COLUMNS], axis=1)
    defaults = ImpedanceCommand(H_BD=np.eye(4))

    def optional(names: list[str], default) -> np.ndarray:
        if all(c in table.column_names for c in names):
            return np.stack([_float_column(table, c, path) for c in names], axis=1)
        return np.tile(np.asarray(default, dtype=float), (N, 1))

    zeta = optional(["damping_ratio"], [defaults.damping_ratio])
    amp = optional(OSC_AMPLITUDE_COLUMNS, defaults.oscillation.amplitude)
    freq = optional(OSC_FREQUENCY_COLUMNS, defaults.oscillation.frequency)
    vmax = optional(["max_linear_velocity", "max_angular_velocity"], [defaults.max_linear_velocity, defaults.max_angular_velocity])
    out = []
    for k in range(N):
        try:
            cmd = ImpedanceCommand(
                H_BD=H[k],
                stiffness=tuple(K[k].tolist()),
                damping_ratio=float(zeta[k, 0]),
                oscillation=Oscillation(amplitude=tuple(amp[k].tolist()), frequency=tuple(freq[k].tolist())),
                max_linear_velocity=float(vmax[k, 0]),
                max_angular_velocity=float(vmax[k, 1]),
            )
        except ConfigError as exc:
            raise RecordingError(path, f"row {k}: invalid command ({exc})") from None
        out.append((float(t[k]), cmd))
    return out
