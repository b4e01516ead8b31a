"""The hole detector: the centre of an environment part's opening in an RGB image (Publication 4 Sec. 4.5).

Input: an image (H, W, 3) uint8 RGB, the calibrated camera (`PinholeCamera`), the part's mesh in its frame
C (the entrance plane at z = 0), its nominal pose H_BCbar and, optionally, where the robot's own body lies
in the image (`self_mask.RobotSilhouette`). Output: a `CameraDetection` or None. Only pixels and the robot's
model are used, so the same code runs on a real camera's images.

Three ways to find the opening, tried in turn:

- whole opening: the part's top face is a bright, unsaturated region and the opening a hole in it; the
  centroid of the hole's contour is the projection of C (Publication 4's blob detector);
- rim fit (flexasm's addition): where the arm or the held part hides part of the opening, the opening's known
  outline is fitted to the rim still seen, near the last detection; the robot's silhouette tells its edges
  from the rim;
- outer outline fit: where the held part covers the opening altogether, the part's outer outline on the same
  top face is fitted the same way (the part is rigid, so its outline locates C as well).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from flexasm.errors import ConfigError
from flexasm.estimation.camera import PinholeCamera
from flexasm.perception.outlines import outline_samples
from flexasm.robot.interface import CameraDetection

__all__ = ["HoleDetector", "HoleDetectorConfig"]


@dataclass(frozen=True)
class HoleDetectorConfig:
    """Detector settings; the segmentation suits an unsaturated, bright aluminium part on a table (beige),
    next to an orange arm and a dark floor."""

    part_max_saturation: int = 30  # of 255, HSV: the part's top face is unsaturated
    part_min_value: int = 120  # of 255, HSV: and bright
    min_hole_area_px: float = 200.0  # px^2, smaller holes in the part's region are noise
    min_solidity: float = 0.9  # area / convex-hull area: an opening cut by an occluder is not whole
    # The rim fit: the opening's outline, placed on the entrance plane of the nominal pose, is fitted to the
    # rim still visible, near the last detection. 0 s: whole openings only (Publication 4's detector).
    track_s: float = 2.0  # s after the last detection in which the rim fit may look for the hole
    search_px: float = 12.0  # px, the search radius right after a detection
    search_px_s: float = 40.0  # px/s the radius grows since (20 mm/s at the hole, twice Publication 4's top speed)
    rim_min_fraction: float = 0.4  # of the outline that must be seen on the rim

    def __post_init__(self):
        if not (self.track_s >= 0 and self.search_px >= 0 and self.search_px_s >= 0):
            raise ConfigError("detector.track_s", (self.track_s, self.search_px, self.search_px_s),
                              "the rim fit's time and search radii must be >= 0")
        if not 0.0 < self.rim_min_fraction <= 1.0:
            raise ConfigError("detector.rim_min_fraction", self.rim_min_fraction, "must lie in (0, 1]")


class HoleDetector:
    """Finds the opening of one environment part in a stream of images.

    camera: the calibrated camera model; env_mesh: the part's mesh in C; H_BCbar: the nominal pose the
    program assumes (the rim fit places the outline on its entrance plane). The detector keeps the last
    detection (`track`, (u, v, t)) for the rim fit and counts its fits (`n_rim_fits`, `n_outline_fits`).
    """

    def __init__(self, camera: PinholeCamera, env_mesh: trimesh.Trimesh, H_BCbar: np.ndarray,
                 config: HoleDetectorConfig | None = None):
        self.camera = camera
        self.cfg = HoleDetectorConfig() if config is None else config
        self.H_BCbar = np.asarray(H_BCbar, dtype=float)
        # The outline of the opening, just below the entrance, and its normals away from the opening (towards
        # the top face), in C; then the part's outer outline at the same height, its normals into the face.
        self.outlines = [outline_samples(env_mesh, -1e-4, spacing=1e-3),
                         outline_samples(env_mesh, -1e-4, spacing=1e-3, which="outer")]
        self.track: tuple[float, float, float] | None = None
        self.n_rim_fits = 0  # detections by the rim fit (the opening partly hidden), either outline
        self.n_outline_fits = 0  # of those: by the part's outer outline (the opening hidden altogether)

    def detect(self, image: np.ndarray, t: float, self_mask: np.ndarray | None = None) -> CameraDetection | None:
        """Centre of the hole opening in an RGB image taken at time t, or None where it is not seen.

        The part's top face is a bright, unsaturated region; the opening is a hole in it (`RETR_CCOMP` lists
        such holes as child contours). The hole's walls and floor show inside it, so its outer boundary is the
        rim of the opening, and the centroid of that contour is the projection of the opening's centre C (a
        circle parallel to the image plane projects to a circle about the projected centre). Blob centre as
        in Pub. 4 Sec. 4.5 ("the center of the area").

        self_mask: (H, W) bool, where the robot's own body lies in the image. An opening whose rim touches it
        is not whole (a straight cut across a square opening leaves a convex blob, off centre); where none is
        whole, the opening's outline is fitted to the rim still seen (`rim_fit`), then the part's outer
        outline. None: whole openings only, the robot's body unknown.
        """
        mask = self.part_mask(image)
        uv = self.whole_opening(mask, self_mask)
        if uv is None and self_mask is not None:
            for k, outline in enumerate(self.outlines):
                uv = self.rim_fit(mask, self_mask, t, outline)
                if uv is not None:
                    self.n_rim_fits += 1
                    self.n_outline_fits += k == 1
                    break
        if uv is None:
            return None
        self.track = (float(uv[0]), float(uv[1]), float(t))
        return CameraDetection(t=float(t), u=float(uv[0]), v=float(uv[1]))

    def part_mask(self, image: np.ndarray) -> np.ndarray:
        """(H, W) bool: the part's top face, bright and unsaturated."""
        cfg = self.cfg
        hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
        return (hsv[:, :, 1] <= cfg.part_max_saturation) & (hsv[:, :, 2] >= cfg.part_min_value)

    def whole_opening(self, mask: np.ndarray, self_mask: np.ndarray | None) -> tuple[float, float] | None:
        """Centroid (u, v) of the largest solid hole in the part's region that the robot does not border."""
        cfg = self.cfg
        contours, hierarchy = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        best, best_area = None, cfg.min_hole_area_px
        for c, (_, _, _, parent) in zip(contours, hierarchy[0] if hierarchy is not None else ()):
            if parent < 0:
                continue  # an outer boundary, not a hole in a part
            area = cv2.contourArea(c)
            if area < best_area:
                continue
            if self_mask is not None and self_mask[c[:, 0, 1], c[:, 0, 0]].any():
                continue  # the robot's body borders it: part of the opening may lie behind it
            hull = cv2.contourArea(cv2.convexHull(c))
            if hull > 0 and area / hull >= cfg.min_solidity:
                best, best_area = c, area
        if best is None:
            return None
        mom = cv2.moments(best)
        # Contour points are pixel indices; pixel (i, j) covers [i, i+1) x [j, j+1) in the model's coordinates.
        return mom["m10"] / mom["m00"] + 0.5, mom["m01"] / mom["m00"] + 0.5

    def rim_fit(self, part: np.ndarray, own: np.ndarray, t: float,
                outline: tuple[np.ndarray, np.ndarray]) -> tuple[float, float] | None:
        """The opening's centre from the part of an outline that is seen, near the last detection, or None.

        outline: points (M, 3) in C on the entrance plane and their normals (M, 3) into the top face: the
        opening's rim, or the part's outer outline (`outline_samples`).

        The outline is placed on the entrance plane of the nominal pose H_BCbar where the last detection's ray
        meets it and projected through the calibrated camera; then shifted in the image to where most of its
        points lie on the rim (a top-face pixel next to one that is neither top face nor robot) with the face
        outside and the opening inside, and refined to the sub-pixel. Accepted only if `rim_min_fraction` of
        the outline is seen, the seen rim fixes both image directions (not one straight edge) and no top face
        shows inside the fitted outline.
        """
        cfg = self.cfg
        if self.track is None or t - self.track[2] > cfg.track_s or len(outline[0]) == 0:
            return None
        u0, v0, t0 = self.track
        placed = self._placed_outline(outline, u0, v0)
        if placed is None:
            return None
        uv, nrm, uv_c = placed
        radius = cfg.search_px + cfg.search_px_s * (t - t0)
        # The region of interest: the outline wherever the search may put it, plus the polarity probes.
        cam = self.camera
        lo = np.maximum(np.floor(uv.min(axis=0) - radius - 8).astype(int), 0)
        hi = np.minimum(np.ceil(uv.max(axis=0) + radius + 8).astype(int), (cam.width, cam.height))
        if np.any(hi - lo < 8):
            return None
        part_r = part[lo[1]:hi[1], lo[0]:hi[0]]
        free = ~part_r & ~own[lo[1]:hi[1], lo[0]:hi[0]]
        rim = part_r & cv2.dilate(free.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        dt = cv2.distanceTransform((~rim).astype(np.uint8), cv2.DIST_L2, 5)
        # Outline points relative to the centre, as indices into the region: a rim pixel is the face's pixel
        # next to the edge, whose centre lies half a pixel out of the opening; pixel i's centre is at i + 0.5.
        rel = uv - uv_c + 0.5 * nrm - 0.5 - lo
        fit = _RimSupport(rel, nrm, dt, part_r, free)
        c = np.array([u0, v0])
        for r, step in ((radius, 2.0 if radius > 16 else 1.0), (2.0, 1.0)):
            cand = _disc(c, r, step)
            c = cand[np.argmax(fit.support(cand).sum(axis=1))]
        seen = fit.support(c[None])[0]
        if seen.sum() < cfg.rim_min_fraction * len(seen):
            return None
        # Sub-pixel: least squares of the distance to the rim over the points seen (bilinear distance map).
        cand = _disc(c, 1.0, 0.1)
        cost = (bilinear(dt, cand[:, None, :] + rel[seen][None]) ** 2).mean(axis=1)
        c = cand[np.argmin(cost)]
        rms = float(np.sqrt(cost.min()))
        ns = nrm[seen]
        both_ways = np.linalg.eigvalsh(ns.T @ ns / len(ns))[0]
        # Inside the fitted outline (4 px against the normals) lies the opening, the robot or, for the outer
        # outline, what surrounds the part; never the top face.
        inside = np.clip(np.rint(c + rel - 4.5 * nrm).astype(int), 0, fit.shape)
        face_inside = part_r[inside[:, 1], inside[:, 0]].mean()
        if rms > 1.0 or both_ways < 0.15 or face_inside > 0.05:
            return None
        return float(c[0]), float(c[1])

    def _placed_outline(self, outline, u0: float, v0: float):
        """The outline on the nominal entrance plane where the ray through (u0, v0) meets it, projected: its
        points (M, 2), their unit image normals (M, 2) and the projected centre (2,); None if not finite."""
        rim_C, normals_C = outline
        cam = self.camera
        H = self.H_BCbar.copy()
        o, d = cam.ray(np.array([[u0, v0]]))
        n = H[:3, 2]
        H[:3, 3] = o + ((H[:3, 3] - o) @ n) / (d[0] @ n) * d[0]
        uv_c = cam.project(H[None, :3, 3])[0]
        P_B = rim_C @ H[:3, :3].T + H[:3, 3]
        uv = cam.project(P_B)
        nrm = cam.project(P_B + 1e-3 * normals_C @ H[:3, :3].T) - uv
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(nrm))):
            return None
        return uv, nrm, uv_c


class _RimSupport:
    """Which outline points lie on the rim for candidate centres, in a region of interest."""

    def __init__(self, rel: np.ndarray, nrm: np.ndarray, dt: np.ndarray, part: np.ndarray, free: np.ndarray):
        self.rel, self.nrm, self.dt, self.part, self.free = rel, nrm, dt, part, free
        self.shape = np.array(dt.shape[::-1]) - 1

    def support(self, centres: np.ndarray) -> np.ndarray:
        """(K, 2) centres -> (K, M) bool: outline point on the rim, the face outside and the opening inside."""
        p = centres[:, None, :] + self.rel[None]
        ok = np.all((p >= 3) & (p <= self.shape - 3), axis=2)
        i = np.clip(np.rint(p).astype(int), 0, self.shape)
        out = np.clip(np.rint(p + 3 * self.nrm).astype(int), 0, self.shape)  # 3 px out: the face
        inn = np.clip(np.rint(p - 3 * self.nrm).astype(int), 0, self.shape)  # 3 px in: the opening (not the robot)
        return (ok & (self.dt[i[..., 1], i[..., 0]] <= 1.5) & self.part[out[..., 1], out[..., 0]]
                & self.free[inn[..., 1], inn[..., 0]])


def _disc(centre, r: float, step: float) -> np.ndarray:
    """(K, 2) grid points `step` apart within radius r of centre."""
    g = np.arange(-r, r + 1e-9, step)
    du, dv = np.meshgrid(g, g)
    keep = du**2 + dv**2 <= r**2 + 1e-9
    return np.asarray(centre) + np.column_stack([du[keep], dv[keep]])


def bilinear(img: np.ndarray, p: np.ndarray) -> np.ndarray:
    """img sampled at fractional indices p (..., 2) = (column, row), clamped to the image."""
    h, w = img.shape
    x = np.clip(p[..., 0], 0, w - 1.001)
    y = np.clip(p[..., 1], 0, h - 1.001)
    i, j = x.astype(int), y.astype(int)
    fx, fy = x - i, y - j
    return ((1 - fx) * (1 - fy) * img[j, i] + fx * (1 - fy) * img[j, i + 1]
            + (1 - fx) * fy * img[j + 1, i] + fx * fy * img[j + 1, i + 1])
