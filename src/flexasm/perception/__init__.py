"""Perception: image -> detections (hole openings, part outlines).

From an RGB image, the calibrated camera model and the robot's model at the measured joints; nothing here
knows the simulator, so the same code runs on a real camera's images.
"""

from flexasm.perception.hole_detector import HoleDetector, HoleDetectorConfig, bilinear
from flexasm.perception.outlines import hole_openings, outline_samples, section_loops
from flexasm.perception.self_mask import RobotGeometry, RobotSilhouette, Shape, fill_convex

__all__ = [
    "HoleDetector",
    "HoleDetectorConfig",
    "RobotGeometry",
    "RobotSilhouette",
    "Shape",
    "bilinear",
    "fill_convex",
    "hole_openings",
    "outline_samples",
    "section_loops",
]
