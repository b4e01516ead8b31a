"""Look at a workcell: MuJoCo's interactive viewer on a display, offscreen PNG frames otherwise."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import mujoco
import numpy as np

from flexasm.errors import FlexasmError
from flexasm.sim.scenarios import get_scenario
from flexasm.sim.workcell import Workcell


class RenderingUnavailable(FlexasmError):
    pass


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def render_frames(wc: Workcell, n: int, width: int, height: int, dt: float = 0.1) -> list[np.ndarray]:
    """Render n RGB frames (passively stepping the physics dt between frames)."""
    try:
        renderer = mujoco.Renderer(wc.model, height=height, width=width)
    except Exception as e:  # no GL backend: OSMesa / EGL missing
        backend = os.environ.get("MUJOCO_GL", "(unset)")
        raise RenderingUnavailable(
            f"offscreen rendering unavailable with MUJOCO_GL={backend} ({type(e).__name__}: {e}); "
            "on Debian install it with `apt-get install libosmesa6` and set MUJOCO_GL=osmesa") from None
    cam = mujoco.MjvCamera()
    cam.lookat[:] = 0.5 * wc.H_BC()[:3, 3] + np.array([0.0, 0.0, 0.25])  # between the arm and the part
    cam.distance, cam.azimuth, cam.elevation = 1.6, 135.0, -20.0
    frames = []
    steps = max(1, int(round(dt / wc.model.opt.timestep)))
    try:
        for i in range(n):
            if i:
                # Hold the arm with gravity compensation only, so the view shows the scene, not a collapse.
                for _ in range(steps):
                    mujoco.mj_step1(wc.model, wc.data)
                    wc.data.ctrl[wc.actuator_ids] = wc.data.qfrc_bias[wc.dof_ids]
                    mujoco.mj_step2(wc.model, wc.data)
            renderer.update_scene(wc.data, camera=cam)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return frames


def view(scenario: str, out: Path, n_frames: int = 1, width: int = 640, height: int = 480) -> Iterator[str]:
    wc = Workcell(get_scenario(scenario).build().workcell)
    if _has_display():
        import mujoco.viewer

        yield f"opening MuJoCo viewer for {scenario} (close the window to end)"
        mujoco.viewer.launch(wc.model, wc.data)
        return
    from PIL import Image

    frames = render_frames(wc, n_frames, width, height)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(frames):
        path = out / f"{scenario}_{i:04d}.png"
        tmp = path.with_name(path.name + ".tmp")
        Image.fromarray(img).save(tmp, format="PNG")
        os.replace(tmp, path)
        yield str(path)
