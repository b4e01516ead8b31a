"""Loading and checking triangle meshes (STL, OBJ, PLY, ... anything trimesh reads).

A mesh that enters flexasm is a closed solid in metres: `load_mesh` refuses
files that are missing, unreadable, empty, in the wrong units (a CAD export in
millimetres read as metres is the usual mistake) or not watertight after a
light repair. Every refusal is a `MeshError` that names the file and the
problem, so the CLI can print it on one line.

`mesh_hash` gives a content hash for caches (voxelmaps, pointshells) and
recordings: two meshes with the same vertices and faces (to 1 nm) hash the same.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import trimesh

from flexasm.errors import MeshError

log = logging.getLogger(__name__)

MAX_DIAGONAL = 2.0  # m; a kit part or product part is smaller than this
MIN_DIAGONAL = 0.5e-3  # m; smaller than this is a unit mistake (or dust)
HASH_DECIMALS = 9  # vertices rounded to 1 nm before hashing


def load_mesh(path) -> trimesh.Trimesh:
    """Read a mesh file into a watertight `trimesh.Trimesh` in metres.

    Raises `MeshError(path, problem)` when the file is missing or unreadable,
    holds no triangles, has a bounding-box diagonal outside
    [MIN_DIAGONAL, MAX_DIAGONAL] (unit check), or is not watertight even after
    a light repair (merge vertices, drop degenerate and duplicate faces, fix
    normals, fill small holes). A repair that succeeded is logged as a warning.
    """
    path = Path(path)
    if not path.exists():
        raise MeshError(path, "file not found")
    if not path.is_file():
        raise MeshError(path, "not a file")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds; all mean "unreadable"
        raise MeshError(path, f"unreadable mesh file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(path, f"no triangle mesh in the file (read as {type(loaded).__name__})")
    return check_mesh(loaded, path)


def check_mesh(mesh: trimesh.Trimesh, path="<mesh>") -> trimesh.Trimesh:
    """The checks of `load_mesh` on a mesh already in memory (returns a repaired copy if needed)."""
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise MeshError(path, "empty mesh (no triangles)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(path, "mesh has NaN or infinite vertex coordinates")
    diagonal = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    if diagonal > MAX_DIAGONAL:
        raise MeshError(
            path,
            f"looks like millimetres read as metres (diagonal {diagonal:.1f} m); "
            f"export in metres or scale by 0.001 (largest accepted diagonal {MAX_DIAGONAL:g} m)",
        )
    if diagonal < MIN_DIAGONAL:
        raise MeshError(
            path,
            f"too small (diagonal {diagonal * 1e3:.4g} mm, less than {MIN_DIAGONAL * 1e3:g} mm); "
            "is it in kilometres, or scaled twice?",
        )
    if _is_sound(mesh):
        return mesh
    repaired = _repair(mesh)
    if not repaired.is_watertight:
        n_open = _count_open_edges(repaired)
        raise MeshError(
            path,
            f"not watertight ({n_open} open edges after repair: merge vertices, drop degenerate and "
            "duplicate faces, fill small holes); close the mesh in a CAD or mesh tool",
        )
    if not repaired.is_winding_consistent:
        raise MeshError(path, "inconsistent face winding that could not be repaired")
    if repaired.volume <= 0:
        raise MeshError(path, f"encloses no volume (volume {repaired.volume:.3g} m^3)")
    log.warning(
        "%s: mesh was not a clean closed solid and was repaired (%d -> %d faces, watertight now)",
        path,
        len(mesh.faces),
        len(repaired.faces),
    )
    return repaired


def _is_sound(mesh: trimesh.Trimesh) -> bool:
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def _repair(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Light repair, without networkx: merge, drop bad faces, fill small holes, fix winding."""
    m = mesh.copy()
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    m = _fill_small_holes(m)
    m = _fix_winding(m)
    if m.is_watertight and m.volume < 0:
        m.invert()
    return m


MAX_HOLE_EDGES = 16  # boundary loops up to this many edges are "small" and get filled


def _fill_small_holes(m: trimesh.Trimesh, max_edges: int = MAX_HOLE_EDGES) -> trimesh.Trimesh:
    """Close boundary loops of at most `max_edges` edges (a fan around the loop's centroid)."""
    f = np.asarray(m.faces)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # (3F, 2)
    key = np.sort(directed, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inv.ravel()] == 1]  # (B, 2) directed a -> b of the face that has it
    if len(boundary) == 0:
        return m
    # the hole runs the other way: b -> a
    nxt: dict[int, int] = {}
    for a, b in boundary:
        if b in nxt:  # a vertex where two holes meet: leave it to the watertight check
            return m
        nxt[int(b)] = int(a)
    vertices = list(map(tuple, m.vertices))
    new_faces = []
    seen: set[int] = set()
    for start in list(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt[start]
        while v != start and v in nxt and v not in seen and len(loop) <= max_edges:
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        if v != start or len(loop) > max_edges:
            continue
        if len(loop) == 3:
            new_faces.append(loop)
            continue
        centre = len(vertices)
        vertices.append(tuple(np.mean(m.vertices[loop], axis=0)))
        new_faces += [[centre, loop[i], loop[(i + 1) % len(loop)]] for i in range(len(loop))]
    if not new_faces:
        return m
    return trimesh.Trimesh(np.array(vertices), np.vstack([f, np.array(new_faces)]), process=True)


def _fix_winding(m: trimesh.Trimesh) -> trimesh.Trimesh:
    """Make neighbouring faces agree in orientation (flip faces by breadth-first propagation)."""
    if m.is_winding_consistent:
        return m
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    f = np.asarray(m.faces)
    pairs = np.asarray(m.face_adjacency)  # (P, 2)
    edges = np.asarray(m.face_adjacency_edges)  # (P, 2) shared vertices

    def has_directed(fi, e):
        fa = f[fi]
        u, v = e[:, :1], e[:, 1:]
        return np.any((fa == u) & (np.roll(fa, -1, axis=1) == v), axis=1)

    inconsistent = has_directed(pairs[:, 0], edges) == has_directed(pairs[:, 1], edges)
    n = len(f)
    data = np.where(inconsistent, 2, 1)
    graph = coo_matrix((np.r_[data, data], (np.r_[pairs[:, 0], pairs[:, 1]], np.r_[pairs[:, 1], pairs[:, 0]])),
                       shape=(n, n)).tocsr()
    flip = np.zeros(n, dtype=bool)
    _, labels = connected_components(graph, directed=False)
    for comp in np.unique(labels):
        root = int(np.flatnonzero(labels == comp)[0])
        order, pred = breadth_first_order(graph, root, directed=False, return_predecessors=True)
        for node in order[1:]:
            p = pred[node]
            flip[node] = flip[p] ^ (graph[p, node] == 2)
    faces = f.copy()
    faces[flip] = faces[flip][:, ::-1]
    return trimesh.Trimesh(m.vertices, faces, process=False)


def _count_open_edges(mesh: trimesh.Trimesh) -> int:
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts != 2))


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """sha256 (hex) of the vertex array rounded to 1 nm and the face array."""
    v = np.round(np.asarray(mesh.vertices, dtype=np.float64), HASH_DECIMALS) + 0.0  # + 0.0: no -0.0
    f = np.asarray(mesh.faces, dtype=np.int64)
    h = hashlib.sha256()
    h.update(np.int64(v.shape[0]).tobytes())
    h.update(np.ascontiguousarray(v).tobytes())
    h.update(np.int64(f.shape[0]).tobytes())
    h.update(np.ascontiguousarray(f).tobytes())
    return h.hexdigest()
