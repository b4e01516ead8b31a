"""The fixed camera of Publication 4 in the simulated workcell (Sec. 6.1, Fig. 8).

A monocular camera about 1.5 m above the table, 1620 x 1220 px, whose blob
detector reports the centre of the hole opening at 18 Hz. Images come from
MuJoCo's offscreen renderer with the render camera set to exactly the
`PinholeCamera` the estimator uses, moved by the configured calibration error
(zero by default: an ideal calibration); the detector is OpenCV on the RGB image,
so it sees what a real camera would: occlusion by the arm and the held part
included.

MuJoCo renders no ambient occlusion, so a blind hole's floor is lit like the
part's top face; for a hole more than its radius off the optical axis the
floor's edge hides behind the rim on one side, and there floor and top face
merge into one bright region. A real hole looks dark (its floor and walls see
little of the room's light): the renderer paints that darkness as a dark cap
just below the rim, the part's own cross-section there. It is scenery drawn from the part's
geometry at its true pose, like the rest of the image; the detector only sees
pixels, and anything above the hole (the peg, the arm) still hides it.

Where the arm or the held part hides part of the opening (the peg approaching it), the detector fits the
opening's known outline to the rim still seen, near the last detection (`CameraSensor._rim_fit`); the robot's
own silhouette, which a real robot draws from its model at the measured joints, tells its edges from the rim.
Where the held part covers the opening altogether (a peg as wide as the hole, right above it), the part's own
outer outline on its top face is fitted the same way: the part is rigid, so its outline locates C as well.

Where offscreen rendering is unavailable (no OSMesa/EGL, or `render=False`)
the sensor falls back to projecting the true hole centre with Gaussian pixel
noise and the occlusion rule of Publication 4 Sec. 6.2; every such detection
carries `fallback=True`, and `CameraSensor.mode` says which one runs.

Only the simulator may use this module: the estimator sees the detections in
`Measurement.detections`, never the ground truth used here.
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass, field
from typing import Literal

import cv2
import mujoco
import numpy as np
import trimesh

from flexasm.errors import ConfigError
from flexasm.estimation.camera import PinholeCamera
from flexasm.geometry import se3
from flexasm.robot.interface import CameraDetection
from flexasm.sim.scenarios import TABLE_XY
from flexasm.sim.view import RenderingUnavailable
from flexasm.sim.workcell import Workcell


# MuJoCo aborts the whole process when a second GL context is tried after one failed (measured with GLFW
# and no display), so the first failure is remembered for the process, and GLFW without a display is not tried.
_gl_failure: str | None = None


def _gl_unavailable() -> str | None:
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    no_display = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if platform.system() == "Linux" and backend in ("", "glfw") and no_display:
        return f"MUJOCO_GL={backend or '(unset)'} needs a display"
    return _gl_failure


def looking_down(position) -> np.ndarray:
    """H_BV of a camera at `position` whose optical axis points straight down (-z of B).

    Vision frame V: x_V = x_B (image right), y_V = -y_B (image down), z_V = -z_B.
    """
    return se3.make_pose(np.diag([1.0, -1.0, -1.0]), np.asarray(position, dtype=float))


def looking_at(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """H_BV of a camera at `position` whose optical axis z_V points at `target`; image up is as near
    to `up` as the axis allows (x_V right, y_V down)."""
    p, t = np.asarray(position, dtype=float), np.asarray(target, dtype=float)
    z = t - p
    if not np.linalg.norm(z) > 0:
        raise ConfigError("camera.target", tuple(t), "coincides with the camera position")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if not np.linalg.norm(x) > 1e-9:
        raise ConfigError("camera.up", tuple(up), "is parallel to the optical axis")
    x /= np.linalg.norm(x)
    return se3.make_pose(np.column_stack([x, np.cross(z, x), z]), p)


@dataclass(frozen=True)
class CameraSensorConfig:
    """Camera and detector settings; defaults from Publication 4 Sec. 6.1 unless noted."""

    # 1.5 m above the table top, straight above the part area (Pub. 4: "mounted rigidly above the table at a
    # distance of approx. 1.5 m").
    H_BV: np.ndarray = field(default_factory=lambda: looking_down((TABLE_XY[0], TABLE_XY[1], 1.5)))
    width: int = 1620  # px, Pub. 4 Sec. 6.1
    height: int = 1220  # px, Pub. 4 Sec. 6.1
    # flexasm's choice: 25 deg shows +-0.33 m across the short (y) side at the table top, so the +-0.25 m
    # region around TABLE_XY, plus half a 140 mm block, stays in view. f = 610 / tan(12.5 deg) = 2751 px,
    # 0.52 mm per px at the hole entrance (1.42 m away).
    fovy_deg: float = 25.0
    rate_hz: float = 18.0  # Hz, Pub. 4 Sec. 6.1 "the hole feature detector provides observations at 18 Hz"
    fallback_sigma_px: float = 1.0  # px, fallback noise; flexasm's choice, about the rendered detector's error
    occlusion_px: float = 100.0  # px, Pub. 4 Sec. 6.2: the held part this close to the hole centre hides it
    render: bool | None = None  # None: render when possible, else fall back; False: always fall back
    # Detector: the aluminium part is unsaturated and bright; the table (beige), the arm (orange) and the
    # floor (dark) are not. The hole opening is a hole in the part's top face.
    part_max_saturation: int = 30  # of 255, HSV
    part_min_value: int = 120  # of 255, HSV
    min_hole_area_px: float = 200.0  # px^2, smaller holes in the mask are noise
    min_solidity: float = 0.9  # area / convex-hull area: a hole cut by an occluder is not reported
    # The rim fit (flexasm's addition, session 25): where the arm or the held part hides part of the opening,
    # the opening's known outline, placed on the entrance plane of the nominal pose, is fitted to the rim
    # still visible, near the last detection. The robot knows where its own body is in the image (its model
    # at the measured joints, drawn through the calibrated camera, `self_margin_px` wider for the calibration
    # error): edges there are its silhouette, not the rim. 0 s: whole openings only (Publication 4).
    track_s: float = 2.0  # s after the last detection in which the rim fit may look for the hole
    search_px: float = 12.0  # px, the search radius right after a detection
    search_px_s: float = 40.0  # px/s the radius grows since (20 mm/s at the hole, twice Publication 4's top speed)
    rim_min_fraction: float = 0.4  # of the outline that must be seen on the rim
    self_margin_px: int = 10  # px the robot's own silhouette is widened (6 px calibration error, plus 4)
    dark_cap_depth: float = 0.5e-3  # m below the entrance C where the hole's darkness is painted
    dark_cap_rgb: tuple[float, float, float] = (0.08, 0.08, 0.09)  # the look of a 60 mm deep blind hole
    # Calibration error: `H_BV` is the pose the program was calibrated to (what the estimator uses); the
    # images are taken from H_BV exp(error), the error a translation (mm) and a rotation vector (deg) in V.
    # Zero: an ideal calibration. A hand-eye calibration at 1.5 m is good to a few mm (flexasm's choice for
    # Publication 4's experiment, `insertion_campaign.PUB4_CAMERA_ERROR`).
    calibration_error_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    calibration_error_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        H = np.asarray(self.H_BV, dtype=float)
        if H.shape != (4, 4) or not np.all(np.isfinite(H)) or not se3.is_rigid(H, atol=1e-6):
            raise ConfigError("camera.H_BV", H.round(4).tolist() if H.size == 16 else H.shape,
                              "is not a rigid 4x4 pose")
        object.__setattr__(self, "H_BV", H)
        if self.width < 1 or self.height < 1:
            raise ConfigError("camera.width", (self.width, self.height), "needs a positive image size")
        if not 0.0 < self.fovy_deg < 180.0:
            raise ConfigError("camera.fovy_deg", self.fovy_deg, "must lie in (0, 180) deg")
        if not self.rate_hz > 0:
            raise ConfigError("camera.rate_hz", self.rate_hz, "must be > 0")
        for name in ("calibration_error_mm", "calibration_error_deg"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"camera.{name}", getattr(self, name), "needs three finite numbers")
            object.__setattr__(self, name, tuple(float(a) for a in v))
        if not (self.track_s >= 0 and self.search_px >= 0 and self.search_px_s >= 0 and self.self_margin_px >= 0):
            raise ConfigError("camera.track_s", (self.track_s, self.search_px, self.search_px_s, self.self_margin_px),
                              "the rim fit's time, search radii and margin must be >= 0")
        if not 0.0 < self.rim_min_fraction <= 1.0:
            raise ConfigError("camera.rim_min_fraction", self.rim_min_fraction, "must lie in (0, 1]")
        if not self.fallback_sigma_px >= 0 or not self.occlusion_px >= 0:
            raise ConfigError("camera.fallback_sigma_px", (self.fallback_sigma_px, self.occlusion_px),
                              "noise and occlusion radius must be >= 0")

    def pinhole(self) -> PinholeCamera:
        """The calibrated camera: the model the estimator is given."""
        return PinholeCamera.from_fovy(self.H_BV, self.fovy_deg, self.width, self.height)

    def true_pinhole(self) -> PinholeCamera:
        """The camera that takes the images: the calibrated one moved by the calibration error."""
        H_VVtrue = se3.make_pose(se3.exp_so3(np.deg2rad(self.calibration_error_deg)),
                                 1e-3 * np.asarray(self.calibration_error_mm))
        return PinholeCamera.from_fovy(self.H_BV @ H_VVtrue, self.fovy_deg, self.width, self.height)


class CameraSensor:
    """Renders the workcell from the fixed camera and detects the hole centre.

    `H_BCbar`: the nominal hole pose the program assumes, checked to be in
    view before any run (default: the workcell's true pose at construction).
    """

    def __init__(self, workcell: Workcell, config: CameraSensorConfig, rng: np.random.Generator,
                 H_BCbar: np.ndarray | None = None):
        self.wc = workcell
        self.cfg = config
        self.rng = rng  # the fallback's pixel noise
        self._camera = self.cfg.true_pinhole()  # renders and detects; the estimator gets `cfg.pinhole()`
        self._H_BCbar = workcell.H_BC() if H_BCbar is None else np.asarray(H_BCbar, dtype=float)
        self._check_geometry(self._H_BCbar)
        self._period = 1.0 / self.cfg.rate_hz
        self._next_t = 0.0
        self.n_detections = 0
        self.n_misses = 0  # images in which no hole was found (occluded, out of view)
        self.n_rim_fits = 0  # detections by the rim fit (the opening partly hidden), either outline
        self.n_outline_fits = 0  # of those: by the part's outer outline (the opening hidden altogether)
        self.last_frame_t: float | None = None
        self._renderer: mujoco.Renderer | None = None
        self._self_renderer: mujoco.Renderer | None = None
        self._track: tuple[float, float, float] | None = None  # (u, v, t) of the last detection
        # The outline of the opening the detector reports, just below the entrance, and its normals away from
        # the opening (towards the top face), in C; the rim fit's model. Then the part's outer outline at the
        # same height, its normals into the top face too.
        mesh = workcell.cfg.env.mesh
        self._outlines = [_outline_samples(mesh, -1e-4, spacing=1e-3),
                          _outline_samples(mesh, -1e-4, spacing=1e-3, which="outer")]
        # Fan triangles (k, 3, 3) of the hole openings in the part frame C (for the dark cap).
        self._cap_C = _fan_triangles(hole_openings(workcell.cfg.env.mesh, -self.cfg.dark_cap_depth),
                                     -self.cfg.dark_cap_depth)
        self.mode: Literal["rendered", "fallback"] = "fallback"
        self.mode_reason = "config.render is False"
        if self.cfg.render is not False:
            try:
                self._renderer = self._make_renderer()
                self.mode, self.mode_reason = "rendered", "offscreen rendering"
            except RenderingUnavailable as e:
                if self.cfg.render:
                    raise
                self.mode_reason = str(e)

    @property
    def camera(self) -> PinholeCamera:
        """The camera that takes the images (ground truth); the estimator's model is `cfg.pinhole()`, the
        same where the calibration error is zero."""
        return self._camera

    # -- configuration checks ------------------------------------------------------
    def _check_geometry(self, H_BCbar: np.ndarray) -> None:
        cam, table_z = self._camera, self.wc.cfg.table_top_z
        if cam.H_BV[2, 3] <= table_z:
            raise ConfigError("camera.H_BV", cam.H_BV[:3, 3].round(3).tolist(), f"is below the table top z={table_z} m")
        if cam.H_BV[2, 2] >= 0.0:  # the optical axis z_V must point down, towards the table
            raise ConfigError("camera.H_BV", cam.H_BV[:3, 2].round(3).tolist(),
                              "optical axis looks away from the table")
        uv = cam.project(H_BCbar[None, :3, 3])
        if not (np.all(np.isfinite(uv)) and cam.in_view(uv)[0]):
            raise ConfigError("camera.H_BV", H_BCbar[:3, 3].round(3).tolist(),
                              f"the nominal hole centre projects to {uv[0].round(1).tolist()} px, "
                              f"outside the {cam.width}x{cam.height} image")

    # -- rendering -----------------------------------------------------------------
    def _make_renderer(self) -> mujoco.Renderer:
        m = self.wc.model
        if self.cfg.width > m.vis.global_.offwidth or self.cfg.height > m.vis.global_.offheight:
            raise ConfigError("camera.width", (self.cfg.width, self.cfg.height),
                              f"exceeds the offscreen buffer {m.vis.global_.offwidth}x{m.vis.global_.offheight}")
        global _gl_failure
        hint = "install libosmesa6 and set MUJOCO_GL=osmesa before Python starts (mujoco reads it on import)"
        if (why := _gl_unavailable()) is not None:
            raise RenderingUnavailable(f"offscreen rendering unavailable ({why}); {hint}")
        try:
            renderer = mujoco.Renderer(m, height=self.cfg.height, width=self.cfg.width)
        except Exception as e:  # no GL backend: OSMesa / EGL missing
            _gl_failure = f"{type(e).__name__}: {e}"
            raise RenderingUnavailable(f"offscreen rendering unavailable ({_gl_failure}); {hint}") from None
        # Sites (C, T, D markers) are ground truth, not paint on the parts: hide them.
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0
        return renderer

    def render(self) -> np.ndarray:
        """(height, width, 3) uint8 RGB image of the workcell's current state."""
        if self._renderer is None:
            raise RenderingUnavailable(f"camera runs in fallback mode: {self.mode_reason}")
        r, cam = self._renderer, self._camera
        r.update_scene(self.wc.data, scene_option=self._option)
        # No hard shadows: a workcell camera is lit diffusely, and the arm's sharp shadow across the part
        # would cut the hole out of the part's region. It also saves the shadow-map pass.
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        _set_gl_camera(r.scene, cam)
        self._add_dark_cap(r.scene)
        return r.render()

    def self_mask(self) -> np.ndarray:
        """(height, width) bool: where the robot's own body (the arm and the held part) lies in the image.

        What a real robot has from its model at the measured joint positions, drawn through the calibrated
        camera (`cfg.pinhole()`), not the one that takes the images; drawn at a quarter of the resolution
        (the segmentation pass costs twice the colour image at full size) and widened by `self_margin_px`.
        """
        if self._renderer is None:
            raise RenderingUnavailable(f"camera runs in fallback mode: {self.mode_reason}")
        k, cam = _SELF_MASK_SCALE, self.cfg.pinhole()
        if self._self_renderer is None:
            self._self_renderer = mujoco.Renderer(self.wc.model, height=-(-cam.height // k), width=-(-cam.width // k))
            m = self.wc.model
            self._self_geoms = np.flatnonzero(~np.isin(m.geom_bodyid, (0, self.wc.env_body)))
        r = self._self_renderer
        small = PinholeCamera(cam.H_BV, cam.fx / k, cam.fy / k, cam.cx / k, cam.cy / k, r.width, r.height)
        r.update_scene(self.wc.data, scene_option=self._option)
        _set_gl_camera(r.scene, small)
        r.enable_segmentation_rendering()
        try:
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        own = (seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[:, :, 0], self._self_geoms)
        big = cv2.resize(own.astype(np.uint8), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
        d = 2 * self.cfg.self_margin_px + 1
        return cv2.dilate(big, np.ones((d, d), np.uint8)).astype(bool)

    def _add_dark_cap(self, scene: mujoco.MjvScene) -> None:
        H_BC = self.wc.H_BC()
        tri_B = self._cap_C @ H_BC[:3, :3].T + H_BC[:3, 3]  # (k, 3, 3)
        rgba = np.array([*self.cfg.dark_cap_rgb, 1.0], dtype=np.float32)
        n = H_BC[:3, 2]
        for a, b, c in tri_B[: scene.maxgeom - scene.ngeom]:
            g = scene.geoms[scene.ngeom]
            # mjGEOM_TRIANGLE draws (0,0,0), (size0,0,0), (0,size1,0) in the geom frame: with unit sizes and
            # the frame's columns (b - a, c - a, n) its corners are a, b, c.
            mat = np.column_stack([b - a, c - a, n])
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_TRIANGLE, np.array([1.0, 1.0, 0.0]), a, mat.ravel(), rgba)
            g.specular = 0.0
            g.shininess = 0.0
            scene.ngeom += 1

    def close(self) -> None:
        for r in (self._renderer, self._self_renderer):
            if r is not None:
                r.close()
        self._renderer = self._self_renderer = None

    # -- detection -----------------------------------------------------------------
    def detect(self, image: np.ndarray, t: float, self_mask: np.ndarray | None = None) -> CameraDetection | None:
        """Centre of the hole opening in an RGB image, or None where it is not seen.

        The part's top face is a bright, unsaturated region; the opening is a
        hole in it (`RETR_CCOMP` lists such holes as child contours). The hole's
        walls and floor show inside it, so its outer boundary is the rim of the
        opening, and the centroid of that contour is the projection of the
        opening's centre C (a circle parallel to the image plane projects to a
        circle about the projected centre). Blob centre as in Pub. 4 Sec. 4.5 ("the center of the area").

        self_mask: where the robot's own body lies in the image (`self_mask()`). An opening whose rim
        touches it is not whole (a straight cut across a square opening leaves a convex blob, off centre);
        where none is whole, the opening's outline is fitted to the rim still seen (`_rim_fit`). None:
        whole openings only, the robot's body unknown.
        """
        mask = self._part_mask(image)
        uv = self._whole_opening(mask, self_mask)
        if uv is None and self_mask is not None:
            for k, outline in enumerate(self._outlines):
                uv = self._rim_fit(mask, self_mask, t, outline)
                if uv is not None:
                    self.n_rim_fits += 1
                    self.n_outline_fits += k == 1
                    break
        if uv is None:
            return None
        self._track = (float(uv[0]), float(uv[1]), float(t))
        return CameraDetection(t=float(t), u=float(uv[0]), v=float(uv[1]))

    def _part_mask(self, image: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
        return (hsv[:, :, 1] <= cfg.part_max_saturation) & (hsv[:, :, 2] >= cfg.part_min_value)

    def _whole_opening(self, mask: np.ndarray, self_mask: np.ndarray | None) -> tuple[float, float] | None:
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

    def _rim_fit(self, part: np.ndarray, own: np.ndarray, t: float,
                 outline: tuple[np.ndarray, np.ndarray]) -> tuple[float, float] | None:
        """The opening's centre from the part of an outline that is seen, near the last detection, or None.

        outline: points (M, 3) in C on the entrance plane and their normals (M, 3) into the top face: the
        opening's rim, or the part's outer outline (`_outline_samples`).

        The outline (`_outline_samples`) is placed on the entrance plane of the nominal pose H_BCbar where the
        last detection's ray meets it and projected through the calibrated camera; then shifted in the image
        to where most of its points lie on the rim (a top-face pixel next to one that is neither top face nor
        robot) with the face outside and the opening inside, and refined to the sub-pixel. Accepted only if
        `rim_min_fraction` of the outline is seen, the seen rim fixes both image directions (not one straight
        edge) and no top face shows inside the fitted outline.
        """
        cfg = self.cfg
        rim_C, normals_C = outline
        if self._track is None or t - self._track[2] > cfg.track_s or len(rim_C) == 0:
            return None
        u0, v0, t0 = self._track
        radius = cfg.search_px + cfg.search_px_s * (t - t0)
        cam = cfg.pinhole()
        H = self._H_BCbar.copy()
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
        # The region of interest: the outline wherever the search may put it, plus the polarity probes.
        lo = np.floor(uv.min(axis=0) - radius - 8).astype(int)
        hi = np.ceil(uv.max(axis=0) + radius + 8).astype(int)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, (cam.width, cam.height))
        if np.any(hi - lo < 8):
            return None
        part_r = part[lo[1]:hi[1], lo[0]:hi[0]]
        free = ~part_r & ~own[lo[1]:hi[1], lo[0]:hi[0]]
        rim = part_r & cv2.dilate(free.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        dt = cv2.distanceTransform((~rim).astype(np.uint8), cv2.DIST_L2, 5)
        # Outline points relative to the centre, as indices into the region: a rim pixel is the face's pixel
        # next to the edge, whose centre lies half a pixel out of the opening; pixel i's centre is at i + 0.5.
        rel = uv - uv_c + 0.5 * nrm - 0.5 - lo
        shape = np.array(dt.shape[::-1]) - 1

        def support(centres: np.ndarray) -> np.ndarray:  # (K, 2) centres -> (K, M) outline points on the rim
            p = centres[:, None, :] + rel[None]
            ok = np.all((p >= 3) & (p <= shape - 3), axis=2)
            i = np.clip(np.rint(p).astype(int), 0, shape)
            out = np.clip(np.rint(p + 3 * nrm).astype(int), 0, shape)  # 3 px out: the face
            inn = np.clip(np.rint(p - 3 * nrm).astype(int), 0, shape)  # 3 px in: the opening (not the robot)
            return (ok & (dt[i[..., 1], i[..., 0]] <= 1.5) & part_r[out[..., 1], out[..., 0]]
                    & free[inn[..., 1], inn[..., 0]])

        def grid(centre, r, step):
            g = np.arange(-r, r + 1e-9, step)
            du, dv = np.meshgrid(g, g)
            keep = du**2 + dv**2 <= r**2 + 1e-9
            return np.asarray(centre) + np.column_stack([du[keep], dv[keep]])

        c = np.array([u0, v0])
        for r, step in ((radius, 2.0 if radius > 16 else 1.0), (2.0, 1.0)):
            cand = grid(c, r, step)
            c = cand[np.argmax(support(cand).sum(axis=1))]
        seen = support(c[None])[0]
        if seen.sum() < cfg.rim_min_fraction * len(seen):
            return None
        # Sub-pixel: least squares of the distance to the rim over the points seen (bilinear distance map).
        cand = grid(c, 1.0, 0.1)
        p = cand[:, None, :] + rel[seen][None]
        cost = (_bilinear(dt, p) ** 2).mean(axis=1)
        c = cand[np.argmin(cost)]
        rms = float(np.sqrt(cost.min()))
        ns = nrm[seen]
        both_ways = np.linalg.eigvalsh(ns.T @ ns / len(ns))[0]
        # Inside the fitted outline (4 px against the normals) lies the opening, the robot or, for the outer
        # outline, what surrounds the part; never the top face.
        inside = np.clip(np.rint(c + rel - 4.5 * nrm).astype(int), 0, shape)
        face_inside = part_r[inside[:, 1], inside[:, 0]].mean()
        if rms > 1.0 or both_ways < 0.15 or face_inside > 0.05:
            return None
        return float(c[0]), float(c[1])

    def detect_fallback(self, t: float) -> CameraDetection | None:
        """The true hole centre projected, with Gaussian pixel noise; None if out of view or occluded.

        Occlusion as in Pub. 4 Sec. 6.2: the held part's frame D projects within
        `occlusion_px` of the hole centre. (The arm itself is not modelled here.)
        """
        cam = self._camera
        uv = cam.project(self.wc.H_BC()[None, :3, 3])
        uv_D = cam.project(self.wc.H_BD()[None, :3, 3])
        if not (np.all(np.isfinite(uv)) and cam.in_view(uv)[0]):
            return None
        if np.all(np.isfinite(uv_D)) and np.linalg.norm(uv - uv_D) < self.cfg.occlusion_px:
            return None
        u, v = uv[0] + self.rng.normal(0.0, self.cfg.fallback_sigma_px, 2)
        return CameraDetection(t=float(t), u=float(u), v=float(v), fallback=True)

    def maybe_detect(self, t: float) -> CameraDetection | None:
        """A detection from an image taken now, if 1/rate_hz has passed since the last image.

        `last_frame_t` is the time of the latest image taken (set whether or not the hole was found)."""
        if t + 1e-9 < self._next_t:
            return None
        self.last_frame_t = float(t)
        # Keep the phase (18 images per simulated second at any sample rate); after a long pause restart.
        self._next_t = self._next_t + self._period if self._next_t + self._period > t else t + self._period
        if self.mode == "rendered":
            det = self.detect(self.render(), t, self.self_mask() if self.cfg.track_s > 0 else None)
        else:
            det = self.detect_fallback(t)
        if det is None:
            self.n_misses += 1
        else:
            self.n_detections += 1
        return det


def _section_loops(mesh: trimesh.Trimesh, z: float) -> list[np.ndarray]:
    """Closed loops (each (n, 2)) of the mesh's cross-section with the plane at height z."""
    segs = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=[0, 0, z])[:, :, :2]

    def key(p):  # segment ends meet at identical points; rounding makes them hashable
        return (round(float(p[0]), 7), round(float(p[1]), 7))

    at: dict[tuple, list[int]] = {}
    for i, (a, b) in enumerate(segs):
        at.setdefault(key(a), []).append(i)
        at.setdefault(key(b), []).append(i)
    unused, loops = set(range(len(segs))), []
    while unused:
        i = unused.pop()
        loop, cur = [segs[i][0]], key(segs[i][1])
        while True:
            nxt = [j for j in at[cur] if j in unused]
            if not nxt:
                break
            unused.discard(nxt[0])
            a, b = segs[nxt[0]]
            p = b if key(a) == cur else a
            loop.append(a if key(a) == cur else b)
            cur = key(p)
        loops.append(np.array(loop))
    return loops


def hole_openings(mesh: trimesh.Trimesh, z: float) -> list[np.ndarray]:
    """Outlines (n, 2) of the openings of a part's cross-section at height z: loops inside another loop."""
    loops = _section_loops(mesh, z)
    return [loop for i, loop in enumerate(loops) if _inside_another(loops, i)]


def _inside_another(loops: list[np.ndarray], i: int) -> bool:
    """Whether loop i lies inside another of the loops (tested at a point of the loop itself: its centroid
    may lie inside an inner loop, the outline of a block around its hole)."""
    c = tuple(float(v) for v in loops[i][0])
    return any(cv2.pointPolygonTest(other.astype(np.float32), c, False) > 0 for j, other in enumerate(loops) if j != i)


_SELF_MASK_SCALE = 4  # the robot's silhouette is drawn at a quarter of the image's resolution


def _set_gl_camera(scene: mujoco.MjvScene, cam: PinholeCamera) -> None:
    """Overwrite the OpenGL camera (both stereo eyes) with a pinhole model: pose, then an off-axis frustum
    whose near-plane edges are the image borders, x = n (u - cx) / fx, y_gl = -n (v - cy) / fy."""
    n, W, H = 0.05, cam.width, cam.height
    for gl in scene.camera:
        gl.pos[:] = cam.H_BV[:3, 3]
        gl.forward[:] = cam.H_BV[:3, 2]  # z_V, the optical axis
        gl.up[:] = -cam.H_BV[:3, 1]  # OpenGL's up is the image's -y
        gl.orthographic = 0
        gl.frustum_near, gl.frustum_far = n, 10.0
        gl.frustum_center = n * (0.5 * W - cam.cx) / cam.fx
        gl.frustum_width = n * 0.5 * W / cam.fx
        gl.frustum_top = n * cam.cy / cam.fy
        gl.frustum_bottom = -n * (H - cam.cy) / cam.fy


def _bilinear(img: np.ndarray, p: np.ndarray) -> np.ndarray:
    """img sampled at fractional indices p (..., 2) = (column, row), clamped to the image."""
    h, w = img.shape
    x = np.clip(p[..., 0], 0, w - 1.001)
    y = np.clip(p[..., 1], 0, h - 1.001)
    i, j = x.astype(int), y.astype(int)
    fx, fy = x - i, y - j
    return ((1 - fx) * (1 - fy) * img[j, i] + fx * (1 - fy) * img[j, i + 1]
            + (1 - fx) * fy * img[j + 1, i] + fx * fy * img[j + 1, i + 1])


def _outline_samples(mesh: trimesh.Trimesh, z: float, spacing: float = 0.5e-3,
                     which: Literal["opening", "outer"] = "opening") -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) every `spacing` along an outline of the cross-section at height z, in C, and their unit
    normals (M, 3) pointing into the material (the top face): `opening`, the opening around C's axis (normals
    away from it); `outer`, the part's outer outline, the largest loop (normals inwards). Empty if there is
    no such loop (no opening; an outer outline that is the opening's own, a part that is only a ring)."""
    if which == "outer":
        loops = _section_loops(mesh, z)
        outer = [lp for i, lp in enumerate(loops) if not _inside_another(loops, i)]
        if not outer or len(outer) == len(loops):  # no opening: its outline is all the detector would see
            return np.zeros((0, 3)), np.zeros((0, 3))
        pts, nrm = _sampled(max(outer, key=lambda lp: abs(_signed_area(lp))), z, spacing)
        return pts, -nrm
    loops = hole_openings(mesh, z)
    around = [lp for lp in loops if cv2.pointPolygonTest(lp.astype(np.float32), (0.0, 0.0), False) > 0]
    if not (around or loops):
        return np.zeros((0, 3)), np.zeros((0, 3))
    return _sampled(max(around or loops, key=lambda lp: abs(_signed_area(lp))), z, spacing)


def _sampled(loop: np.ndarray, z: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) every `spacing` along a closed loop (n, 2) at height z and their outward unit normals."""
    closed = np.vstack([loop, loop[:1]])
    seg = np.diff(closed, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    m = int(np.clip(np.ceil(s[-1] / spacing), 32, 400))
    at = np.linspace(0.0, s[-1], m, endpoint=False)
    k = np.clip(np.searchsorted(s, at, side="right") - 1, 0, len(seg) - 1)
    pts = closed[k] + ((at - s[k]) / np.maximum(s[k + 1] - s[k], 1e-12))[:, None] * seg[k]
    tan = seg[k] / np.linalg.norm(seg[k], axis=1, keepdims=True)
    out = np.column_stack([tan[:, 1], -tan[:, 0]]) * np.sign(_signed_area(loop))  # right of a CCW loop: outward
    zeros = np.zeros((m, 1))
    return np.hstack([pts, zeros + z]), np.hstack([out, zeros])


def _signed_area(loop: np.ndarray) -> float:
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _fan_triangles(openings: list[np.ndarray], z: float) -> np.ndarray:
    """(k, 3, 3) triangles filling each opening as a fan about its centroid (fine for star-shaped openings)."""
    tris = []
    for loop in openings:
        c = loop.mean(axis=0)
        for a, b in zip(loop, np.roll(loop, -1, axis=0)):
            ccw = (a[0] - c[0]) * (b[1] - c[1]) - (a[1] - c[1]) * (b[0] - c[0]) > 0  # faces +z_C, up
            tris.append([[*c, z], [*a, z], [*b, z]] if ccw else [[*c, z], [*b, z], [*a, z]])
    return np.array(tris, dtype=float).reshape(-1, 3, 3)
