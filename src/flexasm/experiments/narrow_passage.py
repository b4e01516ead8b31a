"""Publication 2, Sec. IV (simulated): narrow-passage sampling in the observation of a profile insertion.

Five profile-fixture insertions are recorded with the fixture displaced from its
nominal pose (the scripted nominal-pose strategy, the impedance controller
absorbing the offset, as the paper's robot did). Each recording is filtered
offline `repetitions` times per policy and per N; the final error is
e = |mean position - ground truth| (eq. 12) and the reliability S is the share
of runs with e < 1 mm. Only the recordings' measurements reach the filter.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from flexasm.errors import ConfigError
from flexasm.estimation.config import POLICIES, EstimatorConfig, Touch
from flexasm.estimation.estimator import build_contact_model
from flexasm.estimation.offline import parts_for, run_offline
from flexasm.geometry import se3
from flexasm.robot.recording import Recording

# Publication 2, Fig. 9 / Sec. IV-C and Table I (read off the text: exact bar heights are not printed).
PAPER = {
    "reliability_note": "S > 95 % needs N >= 100 (bridge), N >= 316 (gaussian), N >= 3162 (diffusion)",
    "min_n_for_95": {"bridge": 100, "gaussian": 316, "diffusion": 3162},
    "final_error_mm_large_n": 0.5,
    "particles_per_s": {"diffusion": 180, "gaussian": 110, "bridge": 45},
    "query_ms": 1.0,
}
GOALS = {"bridge_S_at_100": 0.95, "median_error_mm_at_1000": 0.5, "bridge_particles_per_s": 30000}
N_VALUES = (10, 32, 100, 316, 1000, 3162)
SUCCESS_MM = 1.0

# Fixture displacements of the five recordings (mm). Lateral offsets stay inside the 0.5 mm clearance
# of the slot ridges: the fixture has no chamfer, so the open-loop insertion absorbs no more than that
# (0.4 mm in y fails with the oscillation overlay on); along the insertion axis z any offset works.
# Every offset lies inside the prior box (checked): a prior that excludes the truth cannot be recovered from.
RECORDING_OFFSETS_MM = (
    (0.3, -0.2, 3.0),
    (-0.35, 0.15, -2.0),
    (0.1, 0.2, 4.5),
    (-0.2, -0.25, 1.0),
    (0.4, 0.05, -3.0),
)


def check_offsets_in_prior(offsets_mm, cfg: EstimatorConfig) -> None:
    """Publication 2 places the truth inside the initial cube (its mean shifted by a third of the side)."""
    lo = 1e3 * (np.asarray(cfg.prior.offset) - np.asarray(cfg.prior.half_width))
    hi = 1e3 * (np.asarray(cfg.prior.offset) + np.asarray(cfg.prior.half_width))
    for i, off in enumerate(offsets_mm):
        o = np.asarray(off[:3], dtype=float)
        if np.any(o < lo) | np.any(o > hi):
            raise ConfigError(f"recording offsets[{i}]", tuple(off),
                              f"outside the prior box [{np.round(lo, 2).tolist()}, {np.round(hi, 2).tolist()}] mm")


def _recorded_offset_mm(path: Path) -> np.ndarray:
    rec = Recording.load(path)
    return 1e3 * (se3.inv(rec.meta.H_BCbar) @ rec.ground_truth["H_BC"][0])[:3, 3]


@dataclass(frozen=True)
class Run:
    recording: int
    policy: str
    n: int
    repetition: int
    error_mm: float
    steps_per_s: float
    particles_per_s: float
    queries: int


def make_recordings(folder: Path, offsets_mm=RECORDING_OFFSETS_MM,
                    progress: Callable[[str], None] | None = None) -> list[Path]:
    """Record the profile-fixture insertions (reused when present)."""
    from flexasm.experiments.scripted_run import run_scenario  # the simulator only makes the recordings

    paths = []
    for i, off in enumerate(offsets_mm):
        path = folder / f"insertion_{i}"
        if (path / "meta.json").exists() and np.abs(_recorded_offset_mm(path) - np.asarray(off[:3])).max() > 0.05:
            shutil.rmtree(path)  # made for another offset
        if not (path / "meta.json").exists():
            summary, _ = run_scenario("profile-fixture", list(off) + [0.0, 0.0, 0.0], seed=100 + i, record=path)
            if not summary.inserted:
                raise RuntimeError(f"recording {i}: the scripted insertion failed "
                                   f"({summary.reason or summary.outcome})")
            if progress:
                progress(f"recorded {path} (offset {off} mm, final error {summary.final_position_error_mm:.2f} mm)")
        paths.append(path)
    return paths


def ground_truth_position(rec: Recording) -> np.ndarray:
    """True position of C in Cbar at the last measurement (evaluation only)."""
    H_BC = rec.ground_truth["H_BC"][-1]
    return (se3.inv(rec.meta.H_BCbar) @ H_BC)[:3, 3]


# One contact model per worker process (building it is the expensive part).
_CONTACT = {}


def _init_worker(numba_threads: int) -> None:
    """Share the cores between processes instead of oversubscribing them with numba threads."""
    import numba

    numba.set_num_threads(max(1, numba_threads))


def _evaluate(args) -> Run:
    rec_index, path, policy, n, rep, base = args
    rec = Recording.load(path)
    cfg = replace(base, policy=policy, n=n)
    key = (cfg.touch.voxel_size, cfg.touch.point_spacing, cfg.touch.stiffness, cfg.touch.d_t)
    if key not in _CONTACT:
        _CONTACT[key] = build_contact_model(*parts_for(rec.meta), cfg)
    seed = 1000 * rec_index + 10 * rep + POLICIES.index(policy)
    res = run_offline(rec, cfg, seed=seed, contact=_CONTACT[key])
    err = 1e3 * float(np.linalg.norm(res.final[:3] - ground_truth_position(rec)))
    return Run(rec_index, policy, n, rep, err, res.steps_per_s, res.steps_per_s * n, res.n_queries)


# Publication 2: voxelmap 1 mm, pointshell of 5,666 points (3.32 mm spacing gives 5,747).
PUB2_CONFIG = EstimatorConfig(touch=Touch(voxel_size=1e-3, point_spacing=3.32e-3))


def run_experiment(out: Path, n_values=N_VALUES, policies=POLICIES, repetitions: int = 5, n_recordings: int = 5,
                   base: EstimatorConfig = PUB2_CONFIG, workers: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   log: Callable[[str], None] | None = None) -> dict:
    out = Path(out)
    check_offsets_in_prior(RECORDING_OFFSETS_MM[:n_recordings], base)
    rec_paths = make_recordings(out / "recordings", RECORDING_OFFSETS_MM[:n_recordings], progress=log)
    jobs = [(i, str(p), pol, n, rep, base) for i, p in enumerate(rec_paths) for pol in policies
            for n in n_values for rep in range(repetitions)]
    # Expensive jobs first, so the pool ends together.
    jobs.sort(key=lambda j: -j[3] * (3 if j[2] == "bridge" else 2 if j[2] == "gaussian" else 1))
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    runs: list[Run] = []
    t0 = time.perf_counter()
    partial = out / "runs.jsonl"  # each finished run at once, so an interrupted experiment keeps its results
    partial.unlink(missing_ok=True)

    def done(k: int, r: Run) -> None:
        runs.append(r)
        with partial.open("a") as f:
            f.write(json.dumps(asdict(r)) + "\n")
        if progress:
            progress(k + 1, len(jobs))

    if workers == 1:
        for k, j in enumerate(jobs):
            done(k, _evaluate(j))
    else:
        per_worker = max(1, (os.cpu_count() or 1) // workers)
        with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(per_worker,)) as pool:
            for k, r in enumerate(pool.map(_evaluate, jobs)):
                done(k, r)
    wall = time.perf_counter() - t0
    return summarise(runs, n_values, policies, wall, workers)


def summarise(runs: list[Run], n_values, policies, wall_s: float, workers: int) -> dict:
    rel, med, pps = {}, {}, {}
    for pol in policies:
        rel[pol], med[pol] = {}, {}
        for n in n_values:
            e = np.array([r.error_mm for r in runs if r.policy == pol and r.n == n])
            if e.size:
                rel[pol][str(n)] = float(np.mean(e < SUCCESS_MM))
                med[pol][str(n)] = float(np.median(e))
        rates = [r.particles_per_s for r in runs if r.policy == pol]
        pps[pol] = float(np.median(rates)) if rates else float("nan")
    return {
        "simulated": True,
        "reliability": rel,
        "median_error_mm": med,
        "particles_per_s": pps,
        "steps_per_s_at_1000": {pol: float(np.median([r.steps_per_s for r in runs if r.policy == pol and r.n == 1000]))
                                for pol in policies if any(r.policy == pol and r.n == 1000 for r in runs)},
        "paper": PAPER,
        "goals": GOALS,
        "runs": [asdict(r) for r in runs],
        "wall_s": wall_s,
        "workers": workers,
    }


def write_json(result: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, path)
