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

The detector itself is `flexasm.perception.HoleDetector`: it gets the image, the calibrated camera and
the robot's own silhouette (`flexasm.perception.RobotSilhouette`), drawn from the robot's model at the
measured joint positions, the grasp and the held part's mesh, as a real system would; this module only
takes the pictures and hands them over.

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

import mujoco
import numpy as np

from flexasm.errors import ConfigError
from flexasm.estimation.camera import PinholeCamera
from flexasm.geometry import se3
from flexasm.perception import HoleDetector, HoleDetectorConfig, RobotSilhouette, hole_openings
from flexasm.robot.interface import CameraDetection
from flexasm.sim.scenarios import TABLE_XY
from flexasm.sim.view import RenderingUnavailable
from flexasm.sim.workcell import Workcell


# MuJoCo aborts the whole process when a second GL context is tried after one failed (GLFW without a display
# does), so the first failure is remembered for the process, and GLFW without a display is not tried.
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
    # The detector's settings (where each value's source is given); `track_s` 0: whole openings only
    # (Publication 4's detector).
    detector: HoleDetectorConfig = HoleDetectorConfig()
    # The robot's own silhouette (`flexasm.perception.RobotSilhouette`), widened for the calibration error.
    self_margin_px: int = 10  # px: 6 px calibration error (`insertion_campaign.PUB4_CAMERA_ERROR`), plus 4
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
        if not self.self_margin_px >= 0:
            raise ConfigError("camera.self_margin_px", self.self_margin_px, "must be >= 0")
        if not isinstance(self.detector, HoleDetectorConfig):
            raise ConfigError("camera.detector", self.detector, "must be a HoleDetectorConfig")
        if not self.fallback_sigma_px >= 0 or not self.occlusion_px >= 0:
            raise ConfigError("camera.fallback_sigma_px", (self.fallback_sigma_px, self.occlusion_px),
                              "noise and occlusion radius must be >= 0")

    def pinhole(self) -> PinholeCamera:
        """The calibrated camera: the model the estimator and the detector are given."""
        return PinholeCamera.from_fovy(self.H_BV, self.fovy_deg, self.width, self.height)

    def true_pinhole(self) -> PinholeCamera:
        """The camera that takes the images: the calibrated one moved by the calibration error."""
        H_VVtrue = se3.make_pose(se3.exp_so3(np.deg2rad(self.calibration_error_deg)),
                                 1e-3 * np.asarray(self.calibration_error_mm))
        return PinholeCamera.from_fovy(self.H_BV @ H_VVtrue, self.fovy_deg, self.width, self.height)


class CameraSensor:
    """Renders the workcell from the fixed camera and hands the image to the hole detector.

    `H_BCbar`: the nominal hole pose the program assumes, checked to be in
    view before any run (default: the workcell's true pose at construction).
    """

    def __init__(self, workcell: Workcell, config: CameraSensorConfig, rng: np.random.Generator,
                 H_BCbar: np.ndarray | None = None):
        self.wc = workcell
        self.cfg = config
        self.rng = rng  # the fallback's pixel noise
        self._camera = self.cfg.true_pinhole()  # takes the images; the estimator and the detector get `cfg.pinhole()`
        self._H_BCbar = workcell.H_BC() if H_BCbar is None else np.asarray(H_BCbar, dtype=float)
        self._check_geometry(self._H_BCbar)
        self._period = 1.0 / self.cfg.rate_hz
        self._next_t = 0.0
        self.n_detections = 0
        self.n_misses = 0  # images in which no hole was found (occluded, out of view)
        self.last_frame_t: float | None = None
        self._renderer: mujoco.Renderer | None = None
        wcfg = workcell.cfg
        # What the robot knows of itself and the part: the detector and the robot's silhouette, no sim state.
        self.detector = HoleDetector(self.cfg.pinhole(), wcfg.env.mesh, self._H_BCbar, self.cfg.detector)
        self.silhouette = RobotSilhouette(workcell.robot_model, wcfg.held.mesh, wcfg.H_AD,
                                          margin_px=self.cfg.self_margin_px)
        # Fan triangles (k, 3, 3) of the hole openings in the part frame C (for the dark cap).
        self._cap_C = _fan_triangles(hole_openings(wcfg.env.mesh, -self.cfg.dark_cap_depth),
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

    @property
    def n_rim_fits(self) -> int:
        """Detections by the rim fit (the opening partly hidden), either outline."""
        return self.detector.n_rim_fits

    @property
    def n_outline_fits(self) -> int:
        """Of the rim fits: by the part's outer outline (the opening hidden altogether)."""
        return self.detector.n_outline_fits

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

    def self_mask(self, q: np.ndarray | None = None) -> np.ndarray:
        """(height, width) bool: where the robot's own body (the arm and the held part) lies in the image.

        Drawn by `flexasm.perception.RobotSilhouette` from the robot's model at the joint positions q
        (default: the arm's joint positions now, what its encoders report), through the calibrated camera
        (`cfg.pinhole()`), not the one that takes the images, and widened by `self_margin_px`.
        """
        if q is None:
            q = self.wc.data.qpos[self.wc.qpos_ids]
        return self.silhouette.mask(self.cfg.pinhole(), q)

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
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None

    # -- detection -----------------------------------------------------------------
    def detect(self, image: np.ndarray, t: float, self_mask: np.ndarray | None = None) -> CameraDetection | None:
        """Centre of the hole opening in an RGB image, or None where it is not seen (`HoleDetector.detect`).

        self_mask: where the robot's own body lies in the image (`self_mask()`); None: whole openings only.
        """
        return self.detector.detect(image, t, self_mask)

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

    def maybe_detect(self, t: float, q: np.ndarray | None = None) -> CameraDetection | None:
        """A detection from an image taken now, if 1/rate_hz has passed since the last image.

        q: the measured joint positions the robot's silhouette is drawn at (default: the arm's now).
        `last_frame_t` is the time of the latest image taken (set whether or not the hole was found)."""
        if t + 1e-9 < self._next_t:
            return None
        self.last_frame_t = float(t)
        # Keep the phase (18 images per simulated second at any sample rate); after a long pause restart.
        self._next_t = self._next_t + self._period if self._next_t + self._period > t else t + self._period
        if self.mode == "rendered":
            det = self.detect(self.render(), t, self.self_mask(q) if self.cfg.detector.track_s > 0 else None)
        else:
            det = self.detect_fallback(t)
        if det is None:
            self.n_misses += 1
        else:
            self.n_detections += 1
        return det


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


def _fan_triangles(openings: list[np.ndarray], z: float) -> np.ndarray:
    """(k, 3, 3) triangles filling each opening as a fan about its centroid (fine for star-shaped openings)."""
    tris = []
    for loop in openings:
        c = loop.mean(axis=0)
        for a, b in zip(loop, np.roll(loop, -1, axis=0)):
            ccw = (a[0] - c[0]) * (b[1] - c[1]) - (a[1] - c[1]) * (b[0] - c[0]) > 0  # faces +z_C, up
            tris.append([[*c, z], [*a, z], [*b, z]] if ccw else [[*c, z], [*b, z], [*a, z]])
    return np.array(tris, dtype=float).reshape(-1, 3, 3)
