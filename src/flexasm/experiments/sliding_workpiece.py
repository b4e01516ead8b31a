"""Publication 3 Sec. IV (simulated): tracking a hole that the inserted peg pushes over the table.

The peg (79 mm) is inserted into the hole (80 mm) while the hole is held; then
the hole is released onto the planar impedance (free along the motion, 5000 N/m
and 300 Nm/rad otherwise, 10 N friction) and the arm moves: M_t 100 mm along y
of C at 10 mm/s, M_r 10 deg about the hole axis, M_c both. The recordings are
filtered offline with the 6-D state from the start of the motion phase, at a
0.15 s filter cycle (every 5th measurement of 33 Hz).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np

from flexasm.estimation.filter import ParticleFilter
from flexasm.estimation.initial import uniform_box
from flexasm.estimation.moving import ConstraintBased, VelocityBased, spatial_inertia
from flexasm.estimation.offline import parts_for, robot_model_for
from flexasm.estimation.propagation import PureDiffusion
from flexasm.estimation.state_space import PoseState
from flexasm.estimation.tactile import ContactEvaluator, TactileLikelihood, project_out_of_contact
from flexasm.geometry import parts, se3
from flexasm.robot.recording import Recording

PEGS = {
    "round": (partial(parts.round_peg, diameter=0.079), partial(parts.round_hole, diameter=0.080)),
    "square": (partial(parts.square_peg, side=0.079), partial(parts.square_hole, side=0.080)),
}
# Motion phase: (free planar directions of the hole, translation along y of C (m), rotation about z (deg), duration s)
MOTIONS = {"t": (("y",), 0.100, 0.0, 10.0), "r": (("rz",), 0.0, 10.0, 5.0), "c": (("y", "rz"), 0.100, 10.0, 10.0)}
PROPAGATIONS = ("velocity", "constraint", "diffusion")
PAPER = {
    "position_error_mm": "< 0.5 for velocity- and constraint-based (Fig. 9)",
    "round_rotation_error_deg": {"velocity": 6.0, "constraint": 1.0},
    "diffusion": "loses the hole along the hole axis (Fig. 10)",
}
FILTER_EVERY = 5  # 0.15 s filter cycle on 33 Hz measurements (Publication 3)


def record(peg: str, motion: str, path: Path, seed: int = 0) -> Path:
    """Insert, release the hole, push it; write a recording with ground truth (the simulator's part)."""
    from flexasm.robot.interface import ImpedanceCommand
    from flexasm.robot.recording import RecordingWriter
    from flexasm.sim.environment import Sliding
    from flexasm.sim.robot import SimRobot
    from flexasm.sim.run import recording_meta
    from flexasm.sim.scenarios import Scenario
    from flexasm.sim.workcell import Workcell
    from flexasm.skills.scripted import run_scripted_insertion

    held, env = PEGS[peg]
    inst = Scenario(f"sliding-{peg}-{motion}", "Publication 3 sliding workpiece", held=held, env=env).build()
    free, dy, dalpha, duration = MOTIONS[motion]
    wc = Workcell(replace(inst.workcell, env_motion=Sliding(free=free)))
    writer = RecordingWriter(path, recording_meta(inst, seed), overwrite=True)
    phase = {"value": 0}  # ground truth of the protocol: 0 insertion (hole held), 1 released, 2 motion

    def on_sample(m, gt):
        writer.add_measurement(m)
        writer.add_ground_truth(m.t, gt.H_BC, gt.H_BD, gt.contact_force, phase=float(phase["value"]))

    robot = SimRobot(wc, np.random.default_rng(seed), on_sample=on_sample)
    wc.set_environment_held(True)
    res = run_scripted_insertion(robot, inst.path, inst.H_BCbar)
    if res.outcome.value != "completed":
        writer.abort()
        raise RuntimeError(f"insertion failed: {robot.status_reason}")
    wc.set_environment_held(False)
    phase["value"] = 1
    H0 = inst.path.in_base(inst.H_BCbar)[-1]
    m = robot.measure()
    t0 = m.t + 1.0  # one second on the impedance before the motion (the paper's step at k ~ 14)
    while m.t < t0:
        m = robot.measure()
    phase["value"] = 2
    n_cmd = int(round(duration * 5.0))
    for i in range(1, n_cmd + 1):
        s = i / n_cmd
        H = H0.copy()
        H[:3, 3] += inst.H_BCbar[:3, :3] @ np.array([0.0, s * dy, 0.0])
        H[:3, :3] = se3.euler_zyx_to_matrix(np.deg2rad([s * dalpha, 0.0, 0.0])) @ H0[:3, :3]
        robot.command(ImpedanceCommand(H_BD=H))
        t_next = m.t + 0.2
        while m.t < t_next:
            m = robot.measure()
    t_end = m.t + 1.0
    while m.t < t_end:
        m = robot.measure()
    writer.close()
    return path


@dataclass(frozen=True)
class Case:
    peg: str
    motion: str
    propagation: str
    n: int
    repetition: int
    mean_position_error_mm: float
    mean_rotation_error_deg: float
    lost: bool
    mean_position_error_unprojected_mm: float


class Errors(NamedTuple):
    position_mm: float  # of the estimate projected out of contact (`project_out_of_contact`)
    rotation_deg: float
    lost: bool
    position_unprojected_mm: float  # of the particles' mean itself (Publication 3's estimate)


def evaluate(path: Path, propagation: str, n: int, seed: int, mu: float = 0.0,
             sigma_f: float | None = None) -> Errors:
    """Mean position / rotation error of the estimated hole pose over the motion phase (ground truth only here).

    The position is that of the particles' mean moved out of the penetration that explains the measured
    force: at the experiment's k_C = 25 kN/m the ~25 N the peg carries put the mean 1 mm inside the hole's
    surfaces (the unprojected error is reported beside it).

    mu: Coulomb friction in the likelihood (`TactileLikelihood.mu`); 0 is Publication 3's frictionless model.
    sigma_f: the contact force's magnitude fitted around k_C d (`TactileLikelihood.sigma_f`); None: k_C d.
    """
    rec = Recording.load(path)
    meta = rec.meta
    held, env = parts_for(meta)
    from flexasm.contact import ContactModel, PointShell, VoxelMap
    from flexasm.sim.part_geoms import part_inertial  # mass properties of the environment part (a model input)

    contact = ContactModel(VoxelMap.from_part(env, resolution=1e-3), PointShell.from_part(held))
    robot = robot_model_for(meta)
    state = PoseState()
    ev = ContactEvaluator(robot, meta.H_AD, meta.H_BCbar, state, contact)
    sigma = np.r_[np.full(3, 0.1e-3), np.full(3, np.deg2rad(0.1))]  # Publication 3, eq. 31
    if propagation == "velocity":
        prop = VelocityBased(ev, sigma)
    elif propagation == "constraint":
        mass, com, I = part_inertial(env)
        prop = ConstraintBased(ev, sigma, spatial_inertia(mass, com, I))
    else:
        prop = PureDiffusion(np.r_[np.full(3, 1e-3), np.full(3, np.deg2rad(1.0))])  # the paper's baseline, 1 mm
    rng = np.random.default_rng(seed)
    X0 = uniform_box(n, np.zeros(6), np.r_[2e-3, 2e-3, 20e-3, np.full(3, np.deg2rad(1.0))], rng)
    pf = ParticleFilter(X0, prop, TactileLikelihood(ev, 5.0, 0.1e-3, mu, sigma_f), rng)
    gt_t = rec.ground_truth["t"]
    t0 = float(gt_t[np.argmax(rec.ground_truth["phase"] >= 2)])  # evaluation protocol: the motion phase
    ms = rec.measurements
    H_BC_true = rec.ground_truth["H_BC"]
    e_p, e_r, e_raw = [], [], []
    for k in range(0, len(ms), FILTER_EVERY):
        m = ms[k]
        if m.t < t0 - 1.0:
            continue  # the filter starts one second before the motion, on the released hole
        pf.step(m)
        if m.t < t0:
            continue
        x = state.mean(pf.X, pf.weights)
        est, est_raw = se3.pose_from_state(project_out_of_contact(ev, x, m)), se3.pose_from_state(x)
        j = min(np.searchsorted(gt_t, m.t), len(gt_t) - 1)
        true = se3.inv(meta.H_BCbar) @ H_BC_true[j]
        e_p.append(1e3 * np.linalg.norm(est[:3, 3] - true[:3, 3]))
        e_raw.append(1e3 * np.linalg.norm(est_raw[:3, 3] - true[:3, 3]))
        e_r.append(np.rad2deg(se3.rotation_distance(est[:3, :3], true[:3, :3])))
    ep, er = float(np.mean(e_p)), float(np.mean(e_r))
    return Errors(ep, er, bool(ep > 5.0), float(np.mean(e_raw)))


def run_experiment(out: Path, pegs=("round", "square"), motions=("t", "r", "c"), propagations=PROPAGATIONS,
                   n_values=(10, 32, 100, 316, 1000, 3162), repetitions: int = 10, log=None,
                   mu: float = 0.0, sigma_f: float | None = None) -> dict:
    out = Path(out)
    cases = []
    t_start = time.perf_counter()
    for peg in pegs:
        for motion in motions:
            path = out / "recordings" / f"{peg}_{motion}"
            if not (path / "meta.json").exists():
                record(peg, motion, path)
                if log:
                    log(f"recorded {path}")
            for prop in propagations:
                for n in n_values:
                    for rep in range(repetitions):
                        e = evaluate(path, prop, n, seed=rep, mu=mu, sigma_f=sigma_f)
                        cases.append(Case(peg, motion, prop, n, rep, e.position_mm, e.rotation_deg, e.lost,
                                          e.position_unprojected_mm))
    summary = {}
    for c in cases:
        key = (c.peg, c.motion, c.propagation, c.n)
        summary.setdefault(key, []).append(c)
    rows = [{"peg": k[0], "motion": k[1], "propagation": k[2], "n": k[3],
             "mean_position_error_mm": float(np.mean([c.mean_position_error_mm for c in v])),
             "mean_rotation_error_deg": float(np.mean([c.mean_rotation_error_deg for c in v])),
             "mean_position_error_unprojected_mm": float(np.mean([c.mean_position_error_unprojected_mm for c in v])),
             "lost": bool(np.mean([c.lost for c in v]) > 0.5)} for k, v in summary.items()]
    return {"simulated": True, "mu": mu, "sigma_f": sigma_f, "cases": rows, "runs": [asdict(c) for c in cases], "paper": PAPER,
            "wall_s": time.perf_counter() - t_start}
