"""Adaptive path executor (Alg. 6) and locally guided generator (Alg. 7, Publication 5 eq. 1-9)."""

import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.motion.adaptive import AdaptivePathExecutor, LocallyGuidedGenerator, distances
from flexasm.motion.path import ObjectCentricPath


def T(x, y, z, euler=(0.0, 0.0, 0.0)):
    return se3.pose_from_state(np.r_[x, y, z, euler])


def straight_path():
    return ObjectCentricPath(np.stack([T(0, 0, 0.02), T(0, 0, 0.01), T(0, 0, 0.0), T(0, 0, -0.01)]))


def test_executor_schedules_the_next_point_once_the_current_one_is_reached():
    exe = AdaptivePathExecutor(straight_path(), stall_s=None)
    H_BC_hat = T(0.6, 0.0, 0.1)
    # Far from point 0: command point 0 placed at the estimate.
    H = exe.next_target(H_BC_hat, H_BC_hat @ T(0, 0, 0.04))
    assert exe.l == 0 and np.allclose(H, H_BC_hat @ straight_path().H_CD[0])
    # Within d_T,max of point 0: the command goes to point 1 (Alg. 6 lines 13-14).
    H = exe.next_target(H_BC_hat, H_BC_hat @ T(0.001, 0, 0.021))
    assert exe.l == 1 and np.allclose(H, H_BC_hat @ straight_path().H_CD[1])
    # A peg far from point 1 stays there; one that follows the commands walks to the last point, never past it.
    exe.next_target(H_BC_hat, H_BC_hat @ T(0, 0, -0.01))
    assert exe.l == 1
    for _ in range(6):
        exe.next_target(H_BC_hat, H_BC_hat @ straight_path().H_CD[exe.l])
    assert exe.at_last_point and exe.l == 3


def test_executor_follows_the_estimate_not_the_nominal_pose():
    exe = AdaptivePathExecutor(straight_path(), stall_s=None)
    for dx in (0.0, 0.004, -0.007):
        H_BC_hat = T(0.6 + dx, 0.0, 0.1)
        H = exe.next_target(H_BC_hat, H_BC_hat @ T(0, 0, 0.05))
        assert np.isclose(H[0, 3], 0.6 + dx)


def test_rotation_tolerance_blocks_advancing():
    exe = AdaptivePathExecutor(straight_path(), stall_s=None)
    exe.next_target(np.eye(4), T(0, 0, 0.02, (0.0, np.deg2rad(6.0), 0.0)))
    assert exe.l == 0  # 6 deg > d_R,max = 5 deg


def test_stall_rule_passes_a_point_behind_a_contact():
    """A push point beyond a wall (Pub. 4's T-bar) is taken as reached once the arm has settled."""
    exe = AdaptivePathExecutor(straight_path(), stall_s=1.0)
    H_blocked = T(0, 0, 0.035)  # 15 mm from point 0, and it stays there
    for t in np.arange(0.0, 0.95, 0.2):
        exe.next_target(np.eye(4), H_blocked, t=t)
    assert exe.l == 0
    exe.next_target(np.eye(4), H_blocked, t=1.05)
    assert exe.l == 1 and exe.n_stalled == 1
    # Moving again restarts the clock.
    exe.next_target(np.eye(4), T(0, 0, 0.030), t=1.3)
    exe.next_target(np.eye(4), T(0, 0, 0.025), t=1.6)
    assert exe.l == 1


def test_points_already_reached_are_taken_in_one_cycle_unless_alg6_as_printed():
    dense = ObjectCentricPath(np.stack([T(0, 0, 0.02 - 0.002 * k) for k in range(11)]))  # 2 mm apart
    exe = AdaptivePathExecutor(dense, stall_s=None)
    H = exe.next_target(np.eye(4), T(0, 0, 0.02))
    assert exe.l == 3 and np.isclose(H[2, 3], 0.014)  # points 0-2 lie within 5 mm: the first beyond is the target
    printed = AdaptivePathExecutor(dense, stall_s=None, take_reached=False, walk_blocked=False)
    printed.next_target(np.eye(4), T(0, 0, 0.02))
    assert printed.l == 1


def test_in_contact_reached_points_are_taken_at_once_only_on_the_last_straight_run():
    # 10 mm across at z = 0 (2 mm points), then 20 mm down the axis (2 mm points).
    pts = [T(0.010 - 0.002 * k, 0, 0) for k in range(6)] + [T(0, 0, -0.002 * k) for k in range(1, 11)]
    path = ObjectCentricPath(np.stack(pts))
    exe = AdaptivePathExecutor(path, stall_s=None)
    assert exe._final_run == 5  # the last corner (0, 0, 0) starts the run down
    exe.next_target(np.eye(4), T(0.010, 0, 0), free=False)
    assert exe.l == 1  # across, in contact: one point per cycle
    exe.l = 5
    H = exe.next_target(np.eye(4), T(0, 0, -0.0005), free=False)
    assert exe.l == 8 and np.isclose(H[2, 3], -0.006)  # down the axis: the first point beyond d_T,max
    off = AdaptivePathExecutor(path, stall_s=None, take_reached_final=False)
    off.l = 5
    off.next_target(np.eye(4), T(0, 0, -0.0005), free=False)
    assert off.l == 6


def test_a_stuck_part_walks_the_points_no_farther_than_the_one_it_stalled_at():
    """T-bar's way back from the push point: a jammed peg is as far from each of those points as from the
    push point, so each one after the stall takes one cycle, not stall_s; a farther point waits stall_s."""
    pts = [T(0.010, 0, 0), T(0.008, 0, 0), T(0.006, 0, 0), T(0.004, 0, 0), T(-0.004, 0, 0), T(-0.006, 0, 0)]
    exe = AdaptivePathExecutor(ObjectCentricPath(np.stack(pts)), stall_s=1.0, walk_blocked=True)
    H_stuck = T(-0.001, 0, 0.006)  # 12.5 mm from point 0, 7.8 mm from point 3, 7.0 and 8.1 mm from 4 and 5
    t = 0.0
    while exe.l == 0:
        exe.next_target(np.eye(4), H_stuck, t=t)
        t += 0.2
    assert 1.0 <= t <= 1.3 and exe.n_stalled == 1
    for k in (2, 3, 4, 5):  # one per cycle: points 1-4 are no farther than point 0 was
        exe.next_target(np.eye(4), H_stuck, t=t)
        t += 0.2
        assert exe.l == k
    # A farther point (31 mm) is not walked: it waits stall_s on the stall rule's clock, from the walk's end.
    walk = AdaptivePathExecutor(ObjectCentricPath(np.stack([pts[0], pts[3], T(0.03, 0, 0), T(0.03, 0, -0.01)])),
                                stall_s=1.0, walk_blocked=True)
    t, t_far = 0.0, None
    while walk.l < 3:
        walk.next_target(np.eye(4), H_stuck, t=t)
        if walk.l == 2 and t_far is None:
            t_far = t
        t += 0.2
    assert t - t_far >= 1.0


def test_a_part_that_moves_again_ends_the_walk():
    pts = [T(0.010, 0, 0), T(0.008, 0, 0), T(0.006, 0, 0)]
    exe = AdaptivePathExecutor(ObjectCentricPath(np.stack(pts)), stall_s=1.0, walk_blocked=True)
    H_stuck = T(-0.001, 0, 0.006)
    t = 0.0
    while exe.l == 0:
        exe.next_target(np.eye(4), H_stuck, t=t)
        t += 0.2
    exe.next_target(np.eye(4), T(0.002, 0, 0.006), t=t)  # moved 3 mm towards the points in one cycle
    assert exe.l == 1


def test_the_way_to_go_runs_along_the_path_and_taking_a_point_never_lengthens_it():
    # An L: 10 mm across at z = 0, then 30 mm down. The goal is 31.6 mm from the start, the way 40 mm.
    path = ObjectCentricPath(np.stack([T(0.010, 0, 0), T(0.005, 0, 0), T(0, 0, 0), T(0, 0, -0.030)]))
    exe = AdaptivePathExecutor(path, stall_s=None)
    H_BC_hat = T(0.2, -0.1, 0.3)
    at = lambda x, y, z: H_BC_hat @ T(x, y, z)  # noqa: E731
    assert np.isclose(exe.remaining(H_BC_hat, at(0.010, 0, 0.004)), 0.004 + 0.040)
    # Walking across the goal's direction shrinks the way (5 mm), not the goal distance (31.6 -> 30.4 mm).
    exe.next_target(H_BC_hat, at(0.010, 0, 0.004))
    assert exe.l == 1 and np.isclose(exe.remaining(H_BC_hat, at(0.005, 0, 0.004)), 0.004 + 0.035)
    # Points taken while the part stays put: never longer (here equal: the part is on the path's line).
    H = at(0.006, 0, 0)
    before = exe.remaining(H_BC_hat, H)
    exe.l = 2
    assert exe.remaining(H_BC_hat, H) <= before + 1e-12
    # A one-point path: the distance to the goal.
    one = AdaptivePathExecutor(ObjectCentricPath(T(0, 0, -0.030)[None]), stall_s=None)
    assert np.isclose(one.remaining(H_BC_hat, at(0.003, 0.004, -0.030)), 0.005)


def test_press_goes_to_the_last_point():
    exe = AdaptivePathExecutor(straight_path(), stall_s=None)
    exe.press()
    assert exe.at_last_point and np.allclose(exe.next_target(np.eye(4), T(0, 0, 0.0)), straight_path().H_CD[-1])


def test_locally_guided_step_matches_eq_8_9_for_translations():
    """With no rotations, H_BD* = H_BD + (C-hat - C*): the peg takes the best hypothesis' relative pose."""
    rng = np.random.default_rng(0)
    gen = LocallyGuidedGenerator(r_m=5e-3, f=0.0)
    H_BC_hat = T(0.6, 0.0, 0.1)
    H_CT = T(0, 0, -0.06)
    p = H_BC_hat[:3, 3] + rng.uniform(-8e-3, 8e-3, (400, 3))
    H_BC_i = np.stack([se3.make_pose(np.eye(3), pi) for pi in p])
    H_BD = T(0.6 + 0.003, 0.002, 0.1 + 0.02)
    H_next = gen.next_pose(H_BC_hat, H_BC_i, H_CT, H_BD)
    near = np.linalg.norm(p - H_BC_hat[:3, 3], axis=1) < 5e-3
    best = p[near][np.argmin(np.linalg.norm(p[near] + H_CT[:3, 3] - H_BD[:3, 3], axis=1))]
    assert np.allclose(H_next[:3, 3], H_BD[:3, 3] + H_BC_hat[:3, 3] - best, atol=1e-12)
    assert np.allclose(H_next[:3, :3], np.eye(3))


def test_locally_guided_step_realises_the_best_relative_pose_with_rotations():
    """Eq. 6 = 7: the new peg pose relative to C-hat equals the measured peg relative to C*."""
    rng = np.random.default_rng(1)
    gen = LocallyGuidedGenerator(r_m=10e-3, f=0.05)  # eq. 9 from the measured pose
    H_BC_hat = T(0.6, 0.01, 0.1, (0.02, -0.01, 0.03))
    x = np.column_stack([rng.uniform(-6e-3, 6e-3, (200, 3)), rng.normal(0, np.deg2rad(1.0), (200, 3))])
    H_BC_i = H_BC_hat @ se3.pose_from_state(x)
    H_CT = T(0, 0, -0.06)
    H_BD = H_BC_hat @ T(0.002, -0.001, 0.01, (0.0, 0.05, 0.0))
    H_next = gen.next_pose(H_BC_hat, H_BC_i, H_CT, H_BD)
    H_BCs = gen.best_hypothesis(H_BC_hat, H_BC_i, H_CT, H_BD)
    assert np.allclose(se3.inv(H_BC_hat) @ H_next, se3.inv(H_BCs) @ H_BD, atol=1e-12)
    # The chosen hypothesis has the smallest task-specific weight (eq. 3) in the neighbourhood.
    L = gen.weights(H_BC_i, H_CT, H_BD)
    near = np.linalg.norm(H_BC_i[:, :3, 3] - H_BC_hat[:3, 3], axis=1) < 10e-3
    d_T, d_R = distances(H_BCs @ H_CT, H_BD)
    assert np.isclose(d_T + 0.05 * d_R, L[near].min())


def test_holding_the_orientation_turns_a_tilted_part_back_and_moves_it_as_eq_9():
    """A part tilted by a contact: eq. 9 from the measured pose keeps the tilt in the set-point; held, the
    set-point has the estimated target's orientation and the same step in position (translations only)."""
    rng = np.random.default_rng(2)
    H_BC_hat, H_CT = T(0.6, 0.0, 0.1, (0.1, 0.0, 0.0)), T(0, 0, -0.06)
    p = H_BC_hat[:3, 3] + rng.uniform(-4e-3, 4e-3, (200, 3))
    H_BC_i = np.stack([se3.make_pose(H_BC_hat[:3, :3], pi) for pi in p])
    H_BD = H_BC_hat @ T(0.003, 0.002, 0.02, (0.0, np.deg2rad(5.0), 0.0))  # 5 deg tilted
    kept = LocallyGuidedGenerator(r_m=5e-3).next_pose(H_BC_hat, H_BC_i, H_CT, H_BD)
    held = LocallyGuidedGenerator(r_m=5e-3, hold_orientation=True).next_pose(H_BC_hat, H_BC_i, H_CT, H_BD)
    assert np.isclose(np.rad2deg(se3.rotation_distance(kept[:3, :3], H_BD[:3, :3])), 0.0, atol=1e-9)
    assert np.allclose(held[:3, :3], (H_BC_hat @ H_CT)[:3, :3], atol=1e-12)
    assert np.allclose(held[:3, 3], kept[:3, 3], atol=1e-12)


def test_locally_guided_without_neighbours_steps_at_most_r_m_towards_the_estimated_goal():
    gen = LocallyGuidedGenerator(r_m=1e-3)
    H_BC_hat = T(0.6, 0.0, 0.1)
    far = np.stack([T(0.62, 0.0, 0.1)])
    H_CT = T(0, 0, -0.06)
    H_BD = T(0.6, 0, 0.2)
    H_next = gen.next_pose(H_BC_hat, far, H_CT, H_BD)
    assert np.allclose(H_next[:3, 3], [0.6, 0.0, 0.199])  # 1 mm down, the goal at z = 0.04 is 160 mm away
    assert np.allclose(gen.next_pose(H_BC_hat, far, H_CT, T(0.6, 0, 0.0405)), H_BC_hat @ H_CT)  # within r_m


def test_the_approach_step_goes_straight_at_the_estimated_goal_whatever_the_particles():
    """Before the first contact (InsertConfig.approach_force) the local step ignores the neighbourhood: a
    particle beside the estimate would otherwise pull the peg sideways (eq. 8-9 move it by -(C* - C-hat))."""
    gen = LocallyGuidedGenerator(r_m=5e-3)
    H_BC_hat, H_CT, H_BD = T(0.6, 0.0, 0.1), T(0, 0, -0.06), T(0.6, 0, 0.2)
    beside = np.stack([T(0.6, 0.004, 0.1)])  # within r_m of the estimate
    assert abs(gen.next_pose(H_BC_hat, beside, H_CT, H_BD)[1, 3]) > 3e-3  # Alg. 7: 4 mm sideways
    assert np.allclose(gen.approach(H_BC_hat, H_CT, H_BD)[:3, 3], [0.6, 0.0, 0.195])
    exe = AdaptivePathExecutor(ObjectCentricPath(np.stack([H_CT])), local=gen)
    assert np.allclose(exe.next_target(H_BC_hat, H_BD, beside, approach=True), gen.approach(H_BC_hat, H_CT, H_BD))


def test_the_lead_presses_a_settled_cloud_towards_the_goal_and_stops_at_it():
    """A cloud settled to its spread gives eq. 9 a step of that spread; the lead adds `lead` towards the
    estimated goal from where eq. 9 ends, at most up to the goal itself."""
    H_BC_hat, H_CT = T(0.6, 0.0, 0.1), T(0, 0, -0.06)
    settled = np.stack([T(0.6, 0.0, 0.1), T(0.6, 0.0002, 0.1)])  # 0.2 mm apart
    H_BD = T(0.6, 0.0, 0.15)  # 110 mm above the goal at z = 0.04
    plain = LocallyGuidedGenerator(r_m=5e-3).next_pose(H_BC_hat, settled, H_CT, H_BD)
    led = LocallyGuidedGenerator(r_m=5e-3, lead=3e-3).next_pose(H_BC_hat, settled, H_CT, H_BD)
    assert np.linalg.norm(plain[:3, 3] - H_BD[:3, 3]) <= 0.2e-3 + 1e-12  # eq. 9 alone hardly moves
    goal = (H_BC_hat @ H_CT)[:3, 3]
    u = (goal - plain[:3, 3]) / np.linalg.norm(goal - plain[:3, 3])
    assert np.allclose(led[:3, 3], plain[:3, 3] + 3e-3 * u, atol=1e-12)
    assert np.allclose(led[:3, :3], plain[:3, :3])
    near = T(0.6, 0.0, 0.041)  # 1 mm above the goal: the lead ends at the goal
    assert np.allclose(LocallyGuidedGenerator(r_m=5e-3, lead=3e-3).next_pose(
        H_BC_hat, settled[:1], H_CT, near)[:3, 3], goal, atol=1e-12)


@pytest.mark.parametrize("kw", [{"r_m": 0.0}, {"f": -1.0}, {"lead": -1e-3}, {"lead": float("nan")}])
def test_generator_refuses_impossible_parameters(kw):
    with pytest.raises(ConfigError):
        LocallyGuidedGenerator(**kw)


def test_tilt_and_align_roll_tilts_about_x_until_the_part_is_aligned():
    from flexasm.motion.path import T_BAR_PUB4, tilt_and_align_path

    plain, rolled = tilt_and_align_path(0.1, twist=False), tilt_and_align_path(0.1, twist=False, roll_deg=4.0)
    for k in range(len(T_BAR_PUB4)):
        R_rel = plain.H_CD[k][:3, :3].T @ rolled.H_CD[k][:3, :3]
        angle = np.rad2deg(se3.rotation_distance(plain.H_CD[k][:3, :3], rolled.H_CD[k][:3, :3]))
        assert np.allclose(plain.H_CD[k][:3, 3], rolled.H_CD[k][:3, 3])
        if k < 3:  # gamma of ZYX Euler angles: the last rotation, about the part's own x axis
            assert angle == pytest.approx(4.0, abs=1e-6)
            assert np.allclose(R_rel @ [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], atol=1e-9)
        else:
            assert angle < 1e-9
    with pytest.raises(ConfigError, match="roll_deg"):
        tilt_and_align_path(0.1, roll_deg=45.0)


def test_a_peg_pressed_against_a_carried_hole_stalls_relative_to_the_estimate():
    """The hole moves at 2 mm/s and the peg, pressed against it, moves along: in the base frame it never
    rests, relative to the (moving) estimate it does."""
    far = ObjectCentricPath(np.stack([T(0, 0, 0.0), T(0.02, 0, -0.01), T(0, 0, -0.05)]))  # point 1 behind a wall
    base, rel = AdaptivePathExecutor(far), AdaptivePathExecutor(far, stall_relative=True)
    for exe in (base, rel):
        exe.l = 1
        for k in range(40):  # 4 s at 10 Hz; the peg 10 mm short of point 1, carried with the hole
            H_BC_hat = T(0.6, 0.002 * 0.1 * k, 0.1)
            exe.next_target(H_BC_hat, H_BC_hat @ T(0.01, 0, -0.01), t=0.1 * k)
    assert base.l == 1 and base.n_stalled == 0
    assert rel.l == 2 and rel.n_stalled == 1



def test_a_jammed_peg_stalls_relative_to_an_estimate_that_wanders_along_what_the_contact_leaves_open():
    """Round-in-square: the tilted peg jammed on the far rim tells nothing about y, and the moving-hole estimate
    random-walks there by more than stall_m a second. The peg's pose relative to the estimate then always
    "moves"; its distance to the point being approached does not come down, and that is what stalls."""
    far = ObjectCentricPath(np.stack([T(0, 0, 0.0), T(0.02, 0, -0.01), T(0, 0, -0.05)]))
    exe = AdaptivePathExecutor(far, stall_relative=True)
    exe.l = 1
    t = 0.0
    while exe.l == 1 and t < 10.0:  # the peg fixed 10 mm short of point 1, the estimate's y swinging +-3 mm
        H_BC_hat = T(0.6, 0.003 * np.sin(np.pi * t), 0.1)
        exe.next_target(H_BC_hat, T(0.61, 0.0, 0.09), t=t)
        t += 0.1
    assert exe.l == 2 and exe.n_stalled == 1
    assert t <= 2.0 + 0.15  # the best distance is set within the first swing, then stall_s passes
    # A peg that gets closer by more than stall_m a second does not stall.
    moving = AdaptivePathExecutor(far, stall_relative=True)
    moving.l = 1
    for k in range(40):
        H_BC_hat = T(0.6, 0.0, 0.1)
        moving.next_target(H_BC_hat, H_BC_hat @ T(0.01 + 0.0008 * 0.1 * k, 0, -0.01), t=0.1 * k)
    assert moving.l == 1 and moving.n_stalled == 0

def _touchdown(path, vertices):
    """Where the held part's lowest point crosses the entrance plane on the first segment (brute force: 2000 steps)."""
    H0, H1 = path.H_CD[0], path.H_CD[1]
    for s in np.linspace(0.0, 1.0, 2001):
        p = (H0[:3, 3] + s * (H1[:3, 3] - H0[:3, 3])) + vertices @ H0[:3, :3].T
        k = int(np.argmin(p[:, 2]))
        if p[k, 2] <= 0.0:
            return p[k]
    raise AssertionError("the part never reaches the entrance")


def test_touchdown_lead_lets_the_tilted_round_peg_meet_the_entrance_inside_the_opening_at_every_prior_corner():
    """Oracle: the hole's own voxel map. T-bar as published lets the lowest point of Publication 5's round peg
    meet the entrance 7 mm inside the rim; led, it meets it at least the margin inside for every corner of a
    +-20 mm box, the worst corner at the margin (the lead is the least that does it)."""
    from flexasm.contact.voxelmap import VoxelMap
    from flexasm.geometry import parts
    from flexasm.motion.path import tilt_and_align_path
    from flexasm.motion.touchdown import opening_radius, touchdown_lead, with_lead

    peg, hole = parts.round_peg(diameter=0.079), parts.round_hole(diameter=0.080)
    vm = VoxelMap.from_part(hole, resolution=1e-3)
    path = tilt_and_align_path(0.06, twist=False)
    radius = opening_radius(vm.distance, [1.0, 0.0])
    assert abs(radius - 0.040) < 1e-3
    u, margin = 0.020, 0.005

    def clearance(p, corner):  # m from the wall of a hole at `corner`, 2 mm below the entrance (> 0: over the opening)
        return -float(vm.distance(np.array([[p[0] - corner[0], p[1] - corner[1], -2e-3]]))[0])

    corners = [(sx * u, sy * u) for sx in (-1, 1) for sy in (-1, 1)]
    p = _touchdown(path, peg.mesh.vertices)
    assert min(clearance(p, c) for c in corners) < 0.0  # as published: on the top face for a corner beyond it
    lead = touchdown_lead(path, peg.mesh.vertices, radius, (u, u), margin)
    assert 0.02 < lead < 0.05
    p = _touchdown(with_lead(path, lead), peg.mesh.vertices)
    worst = min(clearance(p, c) for c in corners)
    assert abs(worst - margin) < 1.5e-3, worst  # voxel interpolation: about a voxel
    assert touchdown_lead(path, peg.mesh.vertices, radius, (0.002, 0.002), margin) == 0.0  # T-bar's own case


def test_touchdown_lead_leaves_a_part_whose_lowest_edge_spans_the_opening_alone():
    from flexasm.geometry import parts
    from flexasm.motion.path import tilt_and_align_path
    from flexasm.motion.touchdown import touchdown_lead

    path = tilt_and_align_path(0.06, twist=False)
    assert touchdown_lead(path, parts.square_peg().mesh.vertices, 0.040, (0.01, 0.01)) == 0.0


def test_insert_part_starts_the_round_peg_further_back_for_publication_5s_uncertainty():
    from flexasm.sim.scenarios import get_scenario
    from flexasm.skills.insert import InsertConfig, InsertPart, PathSettings, Uncertainty

    inst = get_scenario("round-peg-1mm").build()
    wc = inst.workcell

    def skill(u, **kw):
        return InsertPart(wc.held, wc.env, wc.arm.robot_model(), inst.H_BCbar, Uncertainty("uniform", (u, u, 5e-3)),
                          inst.H_CT, InsertConfig(**kw), path=inst.path)

    wide, narrow, paper = skill(20e-3), skill(2e-3), skill(20e-3, path=PathSettings(touchdown_margin=None))
    assert 0.02 < wide.touchdown_lead < 0.04 and narrow.touchdown_lead == 0.0 and paper.touchdown_lead == 0.0
    assert np.isclose(wide.path.H_CD[0, 0, 3], paper.path.H_CD[0, 0, 3] - wide.touchdown_lead)
    assert np.allclose(wide.path.H_CD[-1], paper.path.H_CD[-1])  # the rest of T-bar unchanged


def test_tilt_and_align_push_depth_moves_only_the_push_against_the_far_wall():
    from flexasm.motion.path import tilt_and_align_path

    paper, deep = tilt_and_align_path(0.06), tilt_and_align_path(0.06, push_depth=0.010)
    assert np.isclose(paper.H_CD[1, 2, 3], -0.002) and np.isclose(deep.H_CD[1, 2, 3], -0.010)
    assert np.allclose(np.delete(paper.H_CD, 1, axis=0), np.delete(deep.H_CD, 1, axis=0))
    with pytest.raises(ConfigError, match="push_depth"):
        tilt_and_align_path(0.06, push_depth=0.07)


def test_tilt_and_align_untwist_turns_the_part_back_just_below_the_fourth_point():
    from flexasm.motion.path import tilt_and_align_path
    from flexasm.sim.scenarios import get_scenario

    paper, turned = tilt_and_align_path(0.06), tilt_and_align_path(0.06, untwist=0.002)
    assert len(turned) == len(paper) + 1
    assert np.allclose(turned.H_CD[:4], paper.H_CD[:4]) and np.allclose(turned.H_CD[-1], paper.H_CD[-1])
    yaw = lambda H: np.rad2deg(np.arctan2(H[1, 0], H[0, 0]))
    assert yaw(paper.H_CD[3]) == pytest.approx(3.0) and yaw(turned.H_CD[3]) == pytest.approx(3.0)
    assert np.allclose(turned.H_CD[4], se3.make_pose(np.eye(3), [0.0, 0.0, -0.012]))  # aligned, 2 mm lower
    # interpolated, every point below the new one is aligned about the axis; as printed they turn back over 60 mm
    fine_paper, fine = paper.interpolated(), turned.interpolated()
    assert max(abs(yaw(H)) for H in fine.H_CD if H[2, 3] < -0.012 + 1e-9) < 1e-9
    assert max(abs(yaw(H)) for H in fine_paper.H_CD if H[2, 3] < -0.012 + 1e-9) > 2.8
    assert len(get_scenario("square-peg").build().path) == len(paper) + 1
    assert len(get_scenario("round-peg").build().path) == len(paper)
    for bad in (0.0, -0.001, 0.07, float("nan")):
        with pytest.raises(ConfigError, match="untwist"):
            tilt_and_align_path(0.06, untwist=bad)
