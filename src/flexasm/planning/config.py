"""Settings of the planner (SI units inside; the file keys carry units)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DisassemblySettings(_Model):
    """Disassembly maps (Publication 1 Sec. 5.1)."""

    # directions: the centres of an n x n grid on each face of the cube, projected onto the sphere;
    # n odd puts the six axis directions in the set, and the set is symmetric under the cube's 48
    # rotations and reflections (so a map of a part turned by 90 deg is a permutation of another).
    grid_per_face: int = Field(7, ge=1, le=41)  # 294 directions, 15.9 deg apart at the face centres
    mesh_grid_per_face: int = Field(5, ge=1, le=41)  # mesh parts (ray casts): 150 directions, 21.8 deg
    mesh_resolution_mm: float = Field(1.0, gt=0)  # mesh parts: signed-distance grid spacing
    mesh_point_spacing_mm: float = Field(2.0, gt=0)  # mesh parts: surface points this far apart
    tolerance_mm: float = Field(0.1, ge=0)  # step 2: each convex piece shrinks by this much
    contact_gap_mm: float = Field(0.5, gt=0)  # parts closer than this touch (the connection graph)
    screw_escape_mm: float = Field(100.0, gt=0)  # modelled: 16 mm shank, 4.4 mm head, screwdriver bit and nose
    far_gap_mm: float = Field(1.0, gt=0)  # kit parts further apart block as their bounding boxes


class GraphSettings(_Model):
    """AND/OR graph generation (Publication 1 Sec. 5.2)."""

    branching: int = Field(3, ge=1)  # feasible cuts kept per node, best priorities first
    full_below: int = Field(8, ge=2)  # nodes with at most this many parts: every connected cut
    max_nodes: int = Field(4000, ge=1)  # past this many nodes, a node keeps only its best cut
    screw_neighbourhood_mm: float = Field(100.0, gt=0)  # screws this close to the last one come next


class GripperSettings(_Model):
    """Schunk WSG 50 parallel gripper (Schunk, WSG 50 data sheet: stroke 110 mm per gripper)."""

    stroke_mm: float = Field(110.0, gt=0)  # total opening, both fingers
    finger_width_mm: float = Field(20.0, gt=0)  # modelled finger: 20 x 10 mm pad, 40 mm long
    finger_depth_mm: float = Field(10.0, gt=0)
    finger_length_mm: float = Field(40.0, gt=0)
    min_grip_mm: float = Field(3.0, ge=0)  # narrower parts than this cannot be held
    profile_grasp_step_mm: float = Field(20.0, gt=0)  # samples along a profile's axis
    clearance_mm: float = Field(1.0, ge=0)  # fingers keep this from the parts they do not hold
    # the housing behind the fingers (WSG 50 data sheet: 146 x 51 x 72.5 mm), its face where the fingers start
    palm_width_mm: float = Field(146.0, ge=0)  # along the closing axis
    palm_thickness_mm: float = Field(51.0, ge=0)  # across it
    palm_depth_mm: float = Field(72.5, ge=0)  # along the approach


class EvaluationSettings(_Model):
    """The search for the chosen sequence (Publication 1 Sec. 5.3: fewest reorientations and tool
    changes, lowest mating difficulty). The weights are this model's choice."""

    reorientation_cost: float = Field(10.0, ge=0)  # per joining not from above (the fixture turned)
    tool_change_cost: float = Field(3.0, ge=0)  # per change of tool between a step and its predecessor
    difficulty_cost: float = Field(1.0, ge=0)  # times the blocked fraction of the directions
    upright_cone_deg: float = Field(45.0, gt=0, le=90)  # joinings within this of "from above" need no turn
    directions_tried: int = Field(64, ge=1)  # free directions tried per cut for a grasp, most upright first


class PlanSettings(_Model):
    disassembly: DisassemblySettings = DisassemblySettings()
    graph: GraphSettings = GraphSettings()
    gripper: GripperSettings = GripperSettings()
    evaluation: EvaluationSettings = EvaluationSettings()
