"""Twist spaces from the contact model's own contact sets (VPS points near the hole's walls)."""

import numpy as np
import pytest

from flexasm.contact import ContactModel, PointShell, VoxelMap
from flexasm.contact.twist_space import contact_spaces
from flexasm.geometry import parts


@pytest.mark.parametrize("peg, hole, free", [("round_peg", "round_hole", 2), ("square_peg", "square_hole", 1)])
def test_peg_inside_hole_has_the_expected_free_directions(peg, hole, free):
    model = ContactModel(VoxelMap.from_part(getattr(parts, hole)(), resolution=1e-3),
                         PointShell.from_part(getattr(parts, peg)()))
    # Half inserted and centred: the side faces lie within 0.1 mm of the walls; the bottom is free.
    H_CD = np.eye(4)
    H_CD[2, 3] = -0.030
    points, normals, depth = model.contact_set(H_CD, band=0.15e-3)
    assert len(points) > 50
    assert np.all(points[:, 2] > 1e-3), "only side points (and the top of the chamfer) may be in the set"
    # Sampled contact sets carry small spurious constraints (the 128-gon's facets block the turn about the
    # axis at 2 % of the largest singular value, chamfer-edge points the slide at 5-7 %): tol 0.1.
    spaces = contact_spaces(points, normals, tol=0.1)
    assert spaces.dim == free
    if peg == "round_peg":
        # Translation along the axis lies in the twist space (for the square peg the one free direction
        # mixes the slide with a weakly constrained tilt: the chamfer-edge points, see above).
        along_z = np.array([0, 0, 1.0, 0, 0, 0])
        assert np.linalg.norm(spaces.T @ (spaces.T.T @ along_z) - along_z) < 0.05  # within 3 deg
