"""Voxelmap-pointshell contact model (dissertation Sec. 3.3.3, eq. 3.18 and 3.19).

    vm = VoxelMap.from_part(hole)            # signed distances of C, cached on disk
    ps = PointShell.from_part(peg)           # surface points + outward normals of D
    model = ContactModel(vm, ps)             # k_C = 25000 N/m, d_t = 2 mm
    res = model.query(H_CD)                  # (N, 4, 4) poses of D in C
    res.distance, res.wrench_D, res.state, res.deepest_point

Kernels (numba) in `kernels`; their plain-numpy reference in `reference` (tests only).
"""

from flexasm.contact.model import (
    ContactModel,
    ContactResult,
    ContactState,
    check_resolution,
    cluster_slack,
    threads,
)
from flexasm.contact.pointshell import PointShell
from flexasm.contact.voxelmap import VoxelMap, cache_root, default_band

__all__ = [
    "ContactModel",
    "ContactResult",
    "ContactState",
    "PointShell",
    "VoxelMap",
    "cache_root",
    "check_resolution",
    "cluster_slack",
    "default_band",
    "threads",
]
