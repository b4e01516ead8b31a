"""Locally guided insertion of AutoMate plugs into their sockets (issue 6, item 5): a first measure of generality.

Each AutoMate assembly folder (`automate_report.assemblies`) holds `asset_plug.obj`
and `asset_socket.obj`, both in the assembled frame M: at the goal the two mesh
frames coincide. flexasm's part frames are re-expressed from M as follows
(translations only, axes those of M, +z the insertion axis pointing out of the
socket, as in all AutoMate assemblies):

- D (plug): the centre of the plug's bounding box in x and y, at the plug's
  lowest point (its tip), +z into the plug, as for the kit pegs. So the
  scenario's default grasp (the plug's top face on the flange, centred on D's
  axis) holds it.
- C (socket): the same x, y (the plug's axis at the goal), at the socket's top
  (its highest point, the entrance), +z up, as for the kit holes; the socket's
  base stands on the table.
- A (flange): the plug hangs `GRASP_STANDOFF` (50 mm) below the flange, its
  top face that far from the flange on D's axis, as if held by a gripper's
  fingers (not modelled as geometry). The scenarios' default grasp (top face on
  the flange) fails for short plugs: the iiwa model's link-7 collision capsule
  reaches 30 mm below the flange and lands on the socket (assembly 00007, a
  19.8 mm cap: the plug stops 10 mm above the socket, no progress).
- T, the goal of D in C: where D is in the assembled pose, a pure translation
  (0, 0, -depth) with depth = socket top - plug tip (it is the assembled pose
  H_MD = I expressed in these frames: H_CT = H_MC^-1 H_MD_goal).

The hole's true pose is off from the nominal by an offset drawn uniformly in
+-2 mm (x, y, z) and +-2 deg (alpha, beta, gamma, about C), and the skill is
told exactly that uniform uncertainty (so the estimator runs the 6-D pose
state). The contact model is built at the AutoMate resolution of
`automate_report` (0.5 mm voxels, 1 mm point shell); everything else is the
skill's default (Publication 5's filter, Publication 4's impedance and
oscillation): no tuning for these parts.

An assembly that cannot be set up (mesh problems, the plug does not fit at
the goal, the arm cannot reach) becomes one row with `success` false,
`outcome` "setup_failed" and the reason; a run that raises becomes a row with
outcome "error" and the reason; the campaign goes on.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from flexasm.contact import automate_report
from flexasm.contact.voxelmap import cache_root
from flexasm.errors import ConfigError, FlexasmError
from flexasm.estimation.estimator import build_contact_model
from flexasm.geometry import parts, se3
from flexasm.sim.scenarios import Scenario
from flexasm.skills.insert import PUB5_ESTIMATOR, STRATEGIES, InsertConfig, InsertPart, Uncertainty

DEFAULT_ROOT = automate_report.DEFAULT_ROOT
POSITION_HALF_WIDTH = 2e-3  # m, issue 6 item 5: +-2 mm
ROTATION_HALF_WIDTH = np.deg2rad(2.0)  # rad, issue 6 item 5: +-2 deg
UNCERTAINTY = Uncertainty("uniform", (POSITION_HALF_WIDTH,) * 3, (ROTATION_HALF_WIDTH,) * 3)
# Publication 5's filter at the resolution automate_report chose for these small parts.
ESTIMATOR = replace(PUB5_ESTIMATOR, touch=replace(PUB5_ESTIMATOR.touch, voxel_size=automate_report.RESOLUTION,
                                                   point_spacing=automate_report.SPACING))
GRASP_STANDOFF = 0.05  # m, flange to the plug's top face (see the module doc)
FIT_TOLERANCE = 0.2e-3  # m, as InsertPart.check: deeper than this at the goal, the plug does not fit
NO_GOAL = "none: a measure of generality (issue 6, item 5)"


def coacd_cache() -> Path:
    """Where the CoACD pieces of the AutoMate meshes are kept (next to the voxel maps)."""
    return cache_root().parent / "coacd"


@dataclass(frozen=True)
class AutomateSetup:
    """One assembly made ready: its scenario (parts in flexasm frames), contact model and notes."""

    name: str
    scenario: Scenario
    contact: object  # ContactModel
    depth_m: float  # socket top - plug tip
    H_MD: np.ndarray  # D (plug) in the assembled mesh frame M
    H_MC: np.ndarray  # C (socket) in M
    notes: dict = field(default_factory=dict)  # build times, pieces, sizes


def frames_from_meshes(plug_bounds: np.ndarray, socket_bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H_MD, H_MC): D at the plug's tip on its bounding-box axis, C at the socket's top on the same axis."""
    cx, cy = 0.5 * (plug_bounds[0, :2] + plug_bounds[1, :2])
    H_MD = se3.make_pose(np.eye(3), np.array([cx, cy, plug_bounds[0, 2]]))
    H_MC = se3.make_pose(np.eye(3), np.array([cx, cy, socket_bounds[1, 2]]))
    return H_MD, H_MC


@functools.lru_cache(maxsize=None)
def _parts(folder: str) -> tuple:
    """(held, env, H_MD, H_MC, notes), built once per process (CoACD pieces also cached on disk)."""
    import trimesh

    folder = Path(folder)
    plug_path, socket_path = folder / "asset_plug.obj", folder / "asset_socket.obj"
    plug_raw = trimesh.load(str(plug_path), force="mesh", process=True)
    socket_raw = trimesh.load(str(socket_path), force="mesh", process=True)
    H_MD, H_MC = frames_from_meshes(np.asarray(plug_raw.bounds), np.asarray(socket_raw.bounds))
    t0 = time.perf_counter()
    held = parts.mesh_part(plug_path, "peg", frames={"D": H_MD}, name=f"{folder.name}_plug", cache_dir=coacd_cache())
    t1 = time.perf_counter()
    # T: D's assembled pose (H_MD), as the socket's frames, re-expressed in C by mesh_part.
    env = parts.mesh_part(socket_path, "hole", frames={"C": H_MC, "T": H_MD}, name=f"{folder.name}_socket",
                          cache_dir=coacd_cache())
    t2 = time.perf_counter()
    notes = {"plug_collision": held.collision_note, "socket_collision": env.collision_note,
             "plug_pieces": len(held.collision), "socket_pieces": len(env.collision),
             "plug_mesh_s": round(t1 - t0, 2), "socket_mesh_s": round(t2 - t1, 2),
             "plug_size_mm": np.round(1e3 * np.ptp(held.mesh.bounds, axis=0), 2).tolist(),
             "socket_size_mm": np.round(1e3 * np.ptp(env.mesh.bounds, axis=0), 2).tolist()}
    return held, env, H_MD, H_MC, notes


@functools.lru_cache(maxsize=None)
def _contact(folder: str, voxel_size: float, point_spacing: float, stiffness: float, d_t: float):
    held, env, *_ = _parts(folder)
    cfg = replace(ESTIMATOR, voxel_size=voxel_size, point_spacing=point_spacing, stiffness=stiffness, d_t=d_t)
    return build_contact_model(held, env, cfg)


def setup(folder: Path, config: InsertConfig) -> AutomateSetup:
    """The scenario and contact model of one assembly, checked as the skill checks before a run.

    Raises what makes the assembly unusable: `FlexasmError` (a mesh that is not watertight, a plug that
    does not fit at the goal, an arm that cannot reach), or anything the mesh tools raise.
    """
    folder = Path(folder)
    held, env, H_MD, H_MC, notes = _parts(str(folder))
    e = config.estimator
    t0 = time.perf_counter()
    contact = _contact(str(folder), e.touch.voxel_size, e.touch.point_spacing, e.touch.stiffness, e.touch.d_t)
    notes = {**notes, "contact_model_s": round(time.perf_counter() - t0, 2)}
    length = float(held.mesh.bounds[1, 2])  # plug tip (D) to its top face
    H_AD = se3.make_pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, length + GRASP_STANDOFF]))
    sc = Scenario(f"automate-{folder.name}", f"AutoMate assembly {folder.name}: plug into socket",
                  held=lambda: held, env=lambda: env, twist=False, H_AD=H_AD)
    inst = sc.build()
    skill = InsertPart(held, env, inst.workcell.arm.robot_model(), inst.H_BCbar, UNCERTAINTY, inst.H_CT, config,
                       path=inst.path if config.strategy != "locally-guided" else None, contact=contact)
    skill.check()  # the plug fits at the goal, the uncertainty suits the strategy
    depth = -float(env.frames["T"][2, 3])
    pen = collision_penetration(held, env, inst.H_CT)
    notes["collision_penetration_at_goal_mm"] = round(1e3 * pen, 3)
    if pen > FIT_TOLERANCE:
        raise ConfigError("socket collision", env.collision_note,
                          f"the plug at the goal lies {1e3 * pen:.2f} mm inside the socket's convex pieces: the "
                          f"decomposition fills the clearance the meshes have, so the physics cannot insert it")
    arm_hits = arm_contacts_at(inst.workcell, inst.H_BCbar @ inst.H_CT)
    if arm_hits:
        raise ConfigError("arm", arm_hits, "at the goal the arm itself collides with the workcell")
    return AutomateSetup(folder.name, sc, contact, depth, H_MD, H_MC, notes)


def draw_offset(rng: np.random.Generator) -> list[float]:
    """A hole offset (x, y, z mm, alpha, beta, gamma deg), uniform within the uncertainty."""
    p = rng.uniform(-1.0, 1.0, 3) * POSITION_HALF_WIDTH * 1e3
    r = rng.uniform(-1.0, 1.0, 3) * np.rad2deg(ROTATION_HALF_WIDTH)
    return [float(v) for v in np.r_[p, r]]


def _failed_row(case: str, outcome: str, reason: str, strategy: str = "", offset_mm_deg=(), seed: int = 0,
                wall_s: float = float("nan"), **extra) -> dict:
    """The row of a run that did not start, with the keys of every other row."""
    from flexasm.experiments.insert_run import InsertRun

    run = InsertRun.refused(case, strategy, "realtime", outcome, reason, offset_mm_deg, seed, wall_s)
    return {"case": case, **run.as_dict(), "offset_mm_deg": list(offset_mm_deg), **extra}


def collision_penetration(held, env, H_CD: np.ndarray, n_samples: int = 4000) -> float:
    """How deep (m) the plug's surface at H_CD lies inside the socket's collision pieces (what MuJoCo sees).

    The convex decomposition may fill a clearance the meshes have: then the physics blocks a goal the
    contact model allows. The plug's vertices and `n_samples` surface points (seeded) against each piece's
    convex hull; 0 where no point is inside any piece.
    """
    import trimesh
    from scipy.spatial import ConvexHull

    pts = np.vstack([held.mesh.vertices, trimesh.sample.sample_surface(held.mesh, n_samples, seed=0)[0]])  # (P, 3)
    pts = pts @ H_CD[:3, :3].T + H_CD[:3, 3]
    depth = 0.0
    for g in env.collision:
        if g.type != "mesh":
            continue
        V = g.vertices @ g.H_PG[:3, :3].T + g.H_PG[:3, 3]  # (M, 3), part frame C
        eq = ConvexHull(V).equations  # (F, 4): n . p + d <= 0 inside, |n| = 1
        signed = pts @ eq[:, :3].T + eq[:, 3]  # (P, F)
        inside = np.all(signed < 0.0, axis=1)
        if np.any(inside):
            depth = max(depth, float(np.max(-np.max(signed[inside], axis=1))))
    return depth


def arm_contacts_at(wc_cfg, H_BD: np.ndarray) -> list[str]:
    """'arm geom / other geom' pairs that penetrate with the held part at H_BD (the arm cannot get there);
    raises `ConfigError` when the arm cannot reach H_BD at all."""
    import mujoco

    from flexasm.sim.workcell import ARM_PREFIX, Workcell

    wc = Workcell(replace(wc_cfg, H_BD_start=H_BD))
    m, d = wc.model, wc.data
    mujoco.mj_forward(m, d)
    hits = []
    for c in d.contact[: d.ncon]:
        a, b = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in (c.geom1, c.geom2))
        if c.dist < 0 and (a.startswith(ARM_PREFIX) != b.startswith(ARM_PREFIX)):
            hits.append(f"{a} / {b}")
    return sorted(set(hits))


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def run_assembly(folder: Path, runs: int, config: InsertConfig, seed: int,
                 done: Callable[[dict], None]) -> dict:
    """Set one assembly up and run it `runs` times; each row goes to `done`. Returns the setup notes."""
    from flexasm.experiments.insert_run import run_insertion
    from flexasm.sim.robot import TimingMode

    name = Path(folder).name
    t0 = time.perf_counter()
    try:
        s = setup(folder, config)
    except Exception as exc:  # the campaign goes on: the reason is the row's
        done(_failed_row(name, "setup_failed", _reason(exc), seed=seed, wall_s=time.perf_counter() - t0))
        return {"assembly": name, "setup": "failed", "reason": _reason(exc), "setup_s": time.perf_counter() - t0}
    info = {"assembly": name, "setup": "ok", "depth_mm": round(1e3 * s.depth_m, 3), "setup_s": time.perf_counter() - t0,
            "H_MD_mm": np.round(1e3 * s.H_MD[:3, 3], 3).tolist(), "H_MC_mm": np.round(1e3 * s.H_MC[:3, 3], 3).tolist(),
            **s.notes}
    for r in range(runs):
        run_seed = seed + r
        offset = draw_offset(np.random.default_rng(run_seed))
        common = {"assembly": name, "strategy": config.strategy, "offset_mm_deg": offset, "seed": run_seed}
        t1 = time.perf_counter()
        try:
            run, _, _ = run_insertion(s.scenario, offset, config, UNCERTAINTY, seed=run_seed,
                                      timing=TimingMode.REALTIME, contact=s.contact)
        except FlexasmError as exc:  # e.g. the arm cannot reach the start pose
            done(_failed_row(name, "setup_failed", _reason(exc), **common, wall_s=time.perf_counter() - t1))
            continue
        except Exception as exc:  # a simulator or numerical failure: recorded, the campaign goes on
            done(_failed_row(name, "error", _reason(exc), **common, wall_s=time.perf_counter() - t1))
            continue
        done({"case": name, **run.as_dict(), **common, "wall_s": time.perf_counter() - t1})
    return info


def run_experiment(out: Path, subset: int = 3, runs: int = 2, strategy: str = "locally-guided", seed: int = 0,
                   timeout_s: float | None = None, root: Path = DEFAULT_ROOT,
                   progress: Callable[[int, int], None] | None = None) -> dict:
    """The first `subset` assemblies (sorted by name), `runs` runs each; the result of `summarise`, plus
    per-assembly setup notes. Each finished row is appended to out/runs.jsonl at once."""
    from flexasm.experiments.insertion_campaign import summarise

    if strategy not in STRATEGIES:
        raise ConfigError("--strategy", strategy, f"must be one of {', '.join(STRATEGIES)}")
    if subset < 1:
        raise ConfigError("--subset", subset, "must be >= 1")
    if runs < 1:
        raise ConfigError("--runs", runs, "must be >= 1")
    root = Path(root)
    if not root.is_dir():
        raise ConfigError("root", str(root), "is not a folder of AutoMate assemblies")
    folders = automate_report.assemblies(root)[:subset]
    if not folders:
        raise ConfigError("root", str(root), "holds no assembly folder with asset_plug.obj and asset_socket.obj")
    config = InsertConfig(strategy=strategy, estimator=ESTIMATOR)
    if timeout_s is not None:
        config = replace(config, timeout_s=float(timeout_s))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    partial = out / "runs.jsonl"
    partial.unlink(missing_ok=True)
    rows: list[dict] = []
    total = len(folders) * runs

    def done(row: dict) -> None:
        rows.append(row)
        with partial.open("a") as f:
            f.write(json.dumps(row, default=float) + "\n")
        if progress:
            progress(len(rows), total)

    t0 = time.perf_counter()
    setups = [run_assembly(f, runs, config, seed + 1000 * i, done) for i, f in enumerate(folders)]
    result = summarise(rows, {}, {"success_rate": NO_GOAL})
    for case, s in result["summary"].items():
        rs = [r for r in rows if r["case"] == case]
        ok = [r for r in rs if r["success"]]
        s["mean_rotation_error_deg"] = (float(np.mean([r["final_rotation_error_deg"] for r in ok])) if ok
                                        else float("nan"))
        s["mean_wall_s_per_run"] = float(np.mean([r["wall_s"] for r in rs]))
    result.update({
        "experiment": "automate", "strategy": strategy, "timing_mode": "realtime", "root": str(root),
        "assemblies": [f.name for f in folders], "runs_per_assembly": runs, "seed": seed,
        "uncertainty": {"kind": "uniform", "position_mm": [POSITION_HALF_WIDTH * 1e3] * 3,
                        "rotation_deg": [float(np.rad2deg(ROTATION_HALF_WIDTH))] * 3},
        "contact_resolution_mm": {"voxel": ESTIMATOR.touch.voxel_size * 1e3,
                                  "point_spacing": ESTIMATOR.touch.point_spacing * 1e3},
        "timeout_s": config.timeout_s,
        "frames": "D: plug tip on its bounding-box axis; C: socket top on the same axis; T = assembled pose of D in C",
        "setups": setups, "wall_s": time.perf_counter() - t0,
    })
    return result
