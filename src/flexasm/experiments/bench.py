"""Benchmarks that print JSON: what a user pays per filter step, through the public API."""

from __future__ import annotations

import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from flexasm.estimation.config import POLICIES
from flexasm.estimation.estimator import Estimator, build_contact_model
from flexasm.estimation.offline import parts_for, robot_model_for
from flexasm.robot.recording import Recording


def machine() -> dict:
    import numba

    return {"cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(), "python": platform.python_version(),
            "platform": platform.platform(), "processor": platform.processor() or platform.machine()}


def bench_recording(folder: Path) -> Path:
    """A fixed profile-fixture recording (made once, reused)."""
    from flexasm.experiments.narrow_passage import make_recordings

    return make_recordings(folder, offsets_mm=((0.3, -0.2, 3.0),))[0]


def bench_estimator(recording: Path, n_values=(100, 320, 1000, 3162), policies=POLICIES, steps: int = 30,
                    first_step: float = 0.6, repeats: int = 3) -> dict:
    """Filter steps per second per policy and N on a window of a recording (the profile inside the fixture).

    Each case: `repeats` runs of `steps` consecutive steps after a warm-up step; the median run counts.
    """
    rec = Recording.load(recording)
    robot = robot_model_for(rec.meta)
    from flexasm.experiments.narrow_passage import PUB2_CONFIG

    base = PUB2_CONFIG
    contact = build_contact_model(*parts_for(rec.meta), base)
    ms = rec.measurements
    k0 = int(first_step * len(ms))
    window = [ms[k] for k in range(k0, min(k0 + steps + 1, len(ms)))]
    cases = []
    for pol in policies:
        for n in n_values:
            cfg = replace(base, policy=pol, n=n)
            rates = []
            for r in range(repeats):
                est = Estimator.create(robot, rec.meta.H_AD, rec.meta.H_BCbar, contact, cfg, np.random.default_rng(r))
                est.filter.step(window[0])  # warm-up: compiles kernels, fills caches
                t0 = time.perf_counter()
                for m in window[1:]:
                    est.filter.step(m)
                rates.append((len(window) - 1) / (time.perf_counter() - t0))
            sps = float(np.median(rates))
            cases.append({"policy": pol, "n": n, "steps_per_s": sps, "particles_per_s": sps * n})
    return {"cases": cases, "recording": str(recording), "steps": len(window) - 1, "machine": machine()}
