"""Build the contact model of every AutoMate plug/socket pair and report cost.

Run: `python -m flexasm.contact.automate_report`.

For each assembly folder (`asset_plug.obj`, `asset_socket.obj`, both in the
assembled frame, so H_CD = I with C and D the mesh frames): the voxel map of
the socket, the point shell of the plug, and one query at the assembled pose.
Prints JSON: per assembly the build times, grid points and bytes, shell
points, distance and state at the assembled pose; then totals and worst cases.

Meshes that stay open after the light repair of `check_mesh` are built with
`allow_open` (winding-number sign everywhere) and flagged `"open": true`.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from flexasm.contact.model import ContactModel, ContactState
from flexasm.contact.pointshell import PointShell
from flexasm.contact.voxelmap import VoxelMap
from flexasm.errors import MeshError
from flexasm.geometry.mesh import check_mesh

DEFAULT_ROOT = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "automate"
RESOLUTION = 0.5e-3  # m; AutoMate clearances are sub-millimetre
SPACING = 1.0e-3  # m; the plugs are 1-10 cm, so a 3 mm shell would be too coarse

log = logging.getLogger(__name__)


def assemblies(root=DEFAULT_ROOT) -> list[Path]:
    """Assembly folders under root that hold both meshes, sorted by name."""
    root = Path(root)
    return sorted(p for p in root.iterdir() if (p / "asset_plug.obj").exists() and (p / "asset_socket.obj").exists())


def load(path: Path) -> tuple[trimesh.Trimesh, bool]:
    """(mesh, open): the checked (maybe repaired) mesh, or the raw one if it stays open."""
    raw = trimesh.load(str(path), force="mesh", process=True)
    try:
        return check_mesh(raw, path), False
    except MeshError as exc:
        if "not watertight" not in str(exc):
            raise
        return raw, True


def build(folder: Path, resolution: float = RESOLUTION, spacing: float = SPACING, cache: bool = False) -> dict:
    """Build and query one assembly; a dict of numbers (see the module doc)."""
    plug, plug_open = load(folder / "asset_plug.obj")
    socket, socket_open = load(folder / "asset_socket.obj")
    t0 = time.perf_counter()
    vm = VoxelMap.from_mesh(socket, resolution, cache=cache, allow_open=socket_open)
    t1 = time.perf_counter()
    ps = PointShell.from_mesh(plug, spacing, allow_open=plug_open)
    t2 = time.perf_counter()
    res = ContactModel(vm, ps).query(np.eye(4))
    return {
        "assembly": folder.name,
        "voxelmap_s": round(t1 - t0, 3),
        "pointshell_s": round(t2 - t1, 3),
        "grid_shape": list(vm.shape),
        "voxels": vm.n_voxels,
        "bytes": vm.nbytes,
        "shell_points": len(ps),
        "distance_mm": round(float(res.distance) * 1e3, 4),
        "state": ContactState(int(res.state)).name,
        "finite": bool(np.isfinite(res.distance) and np.all(np.isfinite(res.wrench_D))),
        "open": {"plug": plug_open, "socket": socket_open},
    }


def summary(rows: list[dict], resolution: float = RESOLUTION) -> dict:
    def worst(key):
        r = max(rows, key=lambda r: r[key])
        return {"assembly": r["assembly"], key: r[key]}

    return {
        "assemblies": len(rows),
        "resolution_mm": resolution * 1e3,
        "total_build_s": round(sum(r["voxelmap_s"] + r["pointshell_s"] for r in rows), 2),
        "total_voxels": sum(r["voxels"] for r in rows),
        "total_bytes": sum(r["bytes"] for r in rows),
        "worst_voxelmap_s": worst("voxelmap_s"),
        "worst_bytes": worst("bytes"),
        "states": {s.name: sum(r["state"] == s.name for r in rows) for s in ContactState},
        "open_meshes": [r["assembly"] for r in rows if r["open"]["plug"] or r["open"]["socket"]],
        "all_finite": all(r["finite"] for r in rows),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=str(DEFAULT_ROOT), help="folder of assembly folders")
    ap.add_argument("--resolution", type=float, default=RESOLUTION, help="voxel edge, m")
    ap.add_argument("--spacing", type=float, default=SPACING, help="point shell spacing, m")
    ap.add_argument("--limit", type=int, default=None, help="only the first N assemblies")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    rows = []
    for folder in assemblies(args.root)[: args.limit]:
        rows.append(build(folder, args.resolution, args.spacing))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"summary": summary(rows, args.resolution), "assemblies": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
