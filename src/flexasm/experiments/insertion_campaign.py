"""Campaigns of simulated adaptive insertions, spread over local processes (or a Ray cluster).

`locally_guided_cases` is Publication 5 Sec. V (Table I/II): the hole offset from
the assumed pose on a grid, the skill started above the assumed pose, success,
execution time and estimation accuracy per run.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from flexasm.robot.interface import Oscillation

# Publication 5, Table II (real robot).
PAPER_LOCALLY_GUIDED = {
    "round": {"success_rate": 21 / 25, "runs": 25, "mean_execution_time_s": 29.47, "execution_time_s_min_max": [15, 59],
              "mean_position_error_mm": 1.100, "mean_rotation_error_deg": 2.513},
    "profile": {"success_rate": 16 / 20, "runs": 20, "mean_execution_time_s": 131.81,
                "execution_time_s_min_max": [69, 258], "mean_position_error_mm": 1.996, "mean_rotation_error_deg": 0.907},
}
GOALS_LOCALLY_GUIDED = {"success_rate": 0.98, "mean_execution_time_s": {"round": 15.0, "profile": 40.0},
                        "mean_position_error_mm": 1.0, "timing_mode": "realtime"}


@dataclass(frozen=True)
class Case:
    """One simulated insertion: which case it belongs to, the scenario, where the hole really is."""

    case: str
    scenario: str
    offset_mm: tuple[float, ...]
    strategy: str
    uncertainty: tuple  # (kind, position m (3,), rotation rad (3,))
    seed: int = 0
    timing: str = "realtime"
    overrides: dict = field(default_factory=dict)  # InsertConfig fields
    estimator: dict = field(default_factory=dict)  # EstimatorConfig fields over Publication 5's
    speed: float = 0.0  # m/s of the carried hole (Publication 4), 0: static
    camera: bool = False  # the fixed camera of Publication 4, its detections fused
    camera_error: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # its calibration error: translation mm, rotation deg
    friction: float | None = None  # sliding friction between the parts; None: the parts' own (0.3)
    detector: str = "flexasm"  # the camera's detector: "flexasm" (rim and outline fits) or "publication-4"
    record: str | None = None  # folder for the run's recording, kept only if the run fails (`run_campaign`)


def smoke(cases: list[Case], timeout_s: float = 3.0) -> list[Case]:
    """The first case with a short time budget: the test suite's check that the campaign runs end to end."""
    from dataclasses import replace

    return [replace(cases[0], overrides={**cases[0].overrides, "timeout_s": timeout_s})]


ROUND_PUB5 = "round-peg-1mm"  # Publication 5 Table I: 79 mm, 1 mm clearance (sessions 5-8 used round-peg's 0.2 mm)


def locally_guided_cases(strategy: str = "locally-guided", which=("round", "profile"), quick: bool = False) -> list[Case]:
    """Publication 5's grids: round peg 5 x 5 hole offsets at 10 mm in x, y (uniform 40 x 40 x 10 mm);
    profile 20 runs, Gaussian sigma = 2 mm.

    The paper places the profile's offsets "on a 10 mm grid" too, which is 5 sigma of its own Gaussian
    uncertainty; we keep the 20 runs on a 5 x 4 grid at 2 mm (one sigma), all inside 2.5 sigma.
    `quick`: 4 round and 4 profile runs (corners of the inner grid).
    """
    cases = []
    if "round" in which:
        g = (-20.0, -10.0, 0.0, 10.0, 20.0) if not quick else (-10.0, 10.0)
        unc = ("uniform", (20e-3, 20e-3, 5e-3), (0.0, 0.0, 0.0))
        # Tilt-and-align from +-20 mm filters every 0.15 s (Publication 3's cycle) instead of every measurement:
        # the 33 Hz likelihood counts one standing contact's correlated torques as independent and the cloud
        # settles across the top face where nothing was observed. Measured (session 8, realtime): 17/25 twice
        # against 12/25 twice at 33 Hz; locally guided at 6.67 Hz 3/25 and 4/25 against 6-9/25 (not used).
        # The jammed peg walks T-bar's way back from the push point (InsertConfig.walk_blocked, session 11).
        ovr = {"filter_rate_hz": 6.67, "walk_blocked": True} if strategy == "tilt-and-align" else {}
        # Locally guided: the oscillation rocks the peg with 2 Nm about x and y instead of Publication 4's 0.5 Nm.
        # Standing flat on the face, the peg's contact carries whatever moment the controller applies, as long
        # as the centre of pressure stays within the support's hull, so a peg held upright says little about
        # where the hole is; rocked, the hull shows: measured (MuJoCo, the peg 20 mm beside the hole, 12 N), the
        # contact carries 0.45 Nm rocked away from the hole (pressure at the far rim) but only 0.06 Nm towards
        # it (at the chord where the face ends), and the peg tips. Realtime grids, first attempts only (no
        # retries, 20 s): the hole found in 8/25 without the rocking, 12/25 at 0.5 Nm, 16/25 at 1 Nm, 14/25 at
        # 2 Nm (13/25 inserted within the 20 s, the most). The whole grid at 2 Nm (session 21): 25/25 (25.2 s,
        # 14 without a retry) against 22/25 (39.1 s, 8 without a retry) with 0.5 Nm the same day.
        # The moments rock at 3.0 and 2.8 Hz instead of Publication 4's 1.5 and 1.4 Hz: each swing that
        # saturates the support's moment is a look at its hull, twice as many a second. Measured (session 22,
        # realtime): 25/25 (17.8 s, 4 retries in all), 24/25 (17.1 s, median 13.1 s, 5 retries; the centre
        # (0, 0) ended `estimator_collapsed` at 1.8 s, dropping into the hole) and 24/25 (16.9 s, 7 retries;
        # (-20, -20) no_progress) against 24/25 (29.8 s, 21 retries) at 1.5/1.4 Hz the same day; at 5.0/4.6 Hz
        # 23/25 (30.5 s, 21 retries); the forces at 3.0/4.0 Hz as well 25/25 (22.2 s, 11 retries).
        # The check by feel holds each push 0.3 s instead of 0.5 s (1.2 s less a run): the peg beside the hole
        # still follows the pushes by 3.1 mm, against 0.9 mm in the hole and the check's 2 mm (MuJoCo,
        # `tests/test_insert_skill.py`). Measured (session 22, realtime): 25/25 (16.3 s, median 11.7 s).
        # The local step presses the peg on the face with 20 N instead of 10 N (`InsertConfig.guide_force`): the
        # moment of the support on the face, which tells where the hole is, grows with the force pressing on it
        # (0.4 Nm at 10 N on the rim of the 79 mm peg, against sigma_tau = 1 Nm). Measured (session 23,
        # realtime): 25/25 (14.3 s, median 10.2 s, 4 retries in all), 24/25 (14.3 s, median 13.1 s, 3 retries;
        # (-20, -20) wedged 2 mm above the floor at 1.02 deg and reported a success, which the check by feel now
        # refuses), then with that rule (the CLI) 25/25 (15.4 s, 3 retries) and 25/25 (15.1 s, 3 retries): 99/100,
        # 14.8 s pooled, against session 22's 25/25 and 24/25 (16.3 and 20.8 s, 6 and 13 retries) at 10 N. At
        # 30 N 25/25 (17.3 s, 8 retries); at 20 N with max_linear_velocity 40 mm/s 25/25 (14.8 s, 9 retries, peak
        # contact forces median 270 N); with verify_s 0.2 s 24/25 (17.3 s; a peg 1.35 mm from the goal at
        # 0.75 deg passed the check).
        # The filter steps at 10 Hz instead of at every measurement (33 Hz): the update is tempered down to the ESS
        # floor (0.3 N particles) in most steps while the peg stands on the face, so at 33 Hz the cloud settled on one
        # side of the peg within 0.5 s of the first touch, often the wrong one (traced at (20, 20) mm: the estimate 39
        # mm off at 1.5 s with a spread of 2 mm; the peg walked away from the hole and retried twice). Measured (session
        # 27, realtime, 2 workers, the grid on eight seed sets, 0-24 and +1000 ... +7000): 200/200, mean 13.5 s (per
        # grid 14.7, 12.4, 16.6, 13.0, 14.9, 11.9, 12.4, 12.4 s; 20 retries) against 199/200, 15.4 s at 33 Hz on the
        # same sets (16.5 (three grids), 14.2, 15.9, 14.6, 12.1, 15.7, 19.0, 15.1 s; 48 retries in 250 runs), lower on
        # six of the eight; 6.67 Hz 16.2 and 16.1 s on seeds 0-24. Position error 0.49 mm either way. At 10 Hz most runs
        # repeat in realtime mode (a step's compute, ~20 ms, is over before the next measurement is due): four grids on
        # seeds 0-24 gave 14.65-14.80 s, 21 of 25 runs the same within 0.7 s.
        if strategy == "locally-guided":
            ovr = {"oscillation": Oscillation(amplitude=(3.0, 3.0, 0.0, 2.0, 2.0, 0.0),
                                              frequency=(1.5, 2.0, 0.0, 3.0, 2.8, 0.0)), "verify_s": 0.3,
                   "guide_force": 20.0, "filter_rate_hz": 10.0}
        # The upright peg (locally guided) rests flat on the top face, held up by the crescent where it overlaps
        # the face: the moment of that support (15 N at ~35 mm, 0.5 Nm) points to the hole (session 21 measured
        # that an upright peg's contact carries no moment, see above; the rocked peg's does). The contact force at
        # the pressure centre explains it (the deepest point is one tip of the crescent), and sigma_tau = 1 Nm
        # (twice the simulated joint noise; the residual at the true hole, force magnitude fitted, is ~0.56 Nm
        # per joint) lets it count. Measured (session 12, realtime): 15/25 and 11/25 against 9/25 with the defaults
        # (12/25 with the deepest point at 1 Nm). Session 14, after the fix of the simulated tau_ext (a free arm had
        # kept its last contact's torques): 8/25, not re-tuned. Session 15, with the press of the local step
        # (`InsertConfig.guide_force`) and a 12 N approach_force: 14/25. First attempts (no retries) at six offsets
        # that failed: 0/6 with this, 0/6 at 2.5 Nm, 0/6 with torque_correlation_s 0.15 s, 1/6 with the defaults
        # (deepest point, 5 Nm); all stood on the top face with the estimate "2 mm deep, its chamfer on the rim".
        # Session 16 traced why: the contact force is k_C d exactly (the papers), and at k_C = 400 kN/m the
        # hypotheses that carry the force of a face contact lie in a shell 0.03 mm thick (7.9 N at 0.02 mm, 40 N
        # at 0.1 mm, sigma_tau 1 Nm). The press on the face varied 0-33 N within 0.5 s (the impedance's lead and
        # the oscillation), so the shell moved by more than the cloud's spread in z and the flat-face hypotheses
        # (the truth among them, predicted free at -0.000 mm) died at each change of force; the "raised" family
        # (the hole 2-3 mm higher, the peg's side on its rim) took over. With the magnitude fitted around k_C d
        # (sigma_f = 20 N, `TactileLikelihood.sigma_f`) the flat-face family lives, spreads across the face as in
        # Publication 5 Fig. 5a, and Alg. 7 finds the hole. Measured (realtime): 21/25 twice (28.8 and 27.7 s, 12
        # and 16 without a retry) against 14/25 (52-59 s, 4 without a retry) in session 15. The failures lay on
        # the grid's edge: traced at (-20, 20), the peg searched the face 15-40 mm inside the box for 80 s. With
        # the prior's support 5 mm wider in x and y (`support_margin`, as tilt-and-align below): 23/25 and 24/25
        # (22.2 and 23.5 s).
        est = ({"contact_application": "pressure", "sigma_tau": 1.0, "sigma_f": 20.0, "support_margin": 5e-3}
               if strategy == "locally-guided" else {})
        # Tilt-and-align: the posterior's support 5 mm wider than the prior's box in x and y; the offsets of the
        # grid's edges lie on the box's edge. Measured (session 13, realtime): 24/25, 24/25 and 25/25 (24.4-24.9 s)
        # against 23/25 (24.0 s) in the same session without it (session 12: 23/25; session 11: 25/25, 24/25);
        # the corner (-20, -20) succeeded in all three, (-20, 20) in one. Session 14 (tau_ext fixed): 25/25, 25.3 s.
        if strategy == "tilt-and-align":
            est = {"support_margin": 5e-3}
        cases += [Case("round", ROUND_PUB5, (x, y, 0.0), strategy, unc, seed=i, overrides=ovr, estimator=est)
                  for i, (x, y) in enumerate((x, y) for x in g for y in g)]
    if "profile" in which:
        gx, gy = ((-4.0, -2.0, 0.0, 2.0, 4.0), (-3.0, -1.0, 1.0, 3.0)) if not quick else ((-2.0, 2.0), (-1.0, 1.0))
        unc = ("gaussian", (2e-3, 2e-3, 2e-3), (0.0, 0.0, 0.0))
        # Locally guided: the contact force's magnitude fitted around k_C d, as for the round peg above (the
        # profile stands on the fixture's top beside the slot as the round peg on its face). Measured (session
        # 16, realtime): 18/20 and 16/20 (30.8 and 25.2 s) against 14/20 (27.8 s) in session 15; the failures stood
        # on the fixture's top, tilted 7-11 deg. Session 20 traced them (all at x = +2..+4 mm): the profile
        # stood with one side on a wall's top and the estimate held the mirror image, the profile on the other
        # wall, 10-12 mm off in x. The moment that tells the sides apart (20 N at ~20 mm, 0.4 Nm) is far below
        # sigma_tau = 5 Nm (session 2 saw the same for the y sides); with the force at the pressure centre and
        # sigma_tau = 1 Nm, as the round peg above, it counts. Measured (realtime, the same day): 20/20 twice
        # (17.4 and 23.3 s, 2 and 6 retries in all) against 16/20 (34.0 s, 27 retries) with sigma_f alone.
        est = ({"sigma_f": 20.0, "contact_application": "pressure", "sigma_tau": 1.0}
               if strategy == "locally-guided" else {})
        cases += [Case("profile", "profile-fixture", (x, y, 0.0), strategy, unc, seed=100 + i, estimator=est)
                  for i, (x, y) in enumerate((x, y) for x in gx for y in gy)]
    return cases


# Publication 4, Table 2 and Fig. 16 (real robot; hole carried at 2 mm/s).
PAPER_MOVING_HOLE = {
    "success": "10/10 for each pair (hole static before, moving at 2 mm/s)",
    "mean_final_error_mm": {"round-peg": 1.75, "square-peg": 2.48, "round-in-square": 1.08},
    "max_final_error_mm": 5.96,
    "modalities": "with the hole moving only vision + touch succeeds (touch alone and vision alone fail)",
}
GOALS_MOVING_HOLE = {"success": "10/10 per pair at 2 and 10 mm/s", "mean_final_error_mm": 1.0}
MOVING_HOLE_PAIRS = ("square-peg", "round-in-square", "round-peg")
MODALITY_PAIR = "round-peg"  # Publication 4 Fig. 16 compares the modalities on the cylindrical pair P_o
# Publication 4 Table 1: N = 320, sigma_d = 0.5 mm, constant velocity + bridge test; the peg starts
# moving at step 25, away from the hole so that the camera sees it first. flexasm's additions (session 3,
# each against a measured failure): an image without a detection is negative information (p_miss); a
# detection no particle explains puts 10 % of the particles on its ray (sensor resetting); the occlusion
# rule judges the detection, not the particles (the paper's rule made a cloud under the peg immune to
# the camera).
# The contact force's magnitude fitted around k_C d (sigma_f, as the locally guided grids, session 16): the
# peg pressed on the carried hole's top face is a face contact too. Measured (realtime, 3 runs per pair):
# 10 mm/s 5/9 (square 2/3, round-in-square 0/3, round 3/3) against 2/9 in session 15, and on three further
# offsets per pair 2/9 (2/3, 0/3, 0/3) against 1/9 without it (same session); 2 mm/s 6/9 (3/3, 0/3, 3/3)
# against 5/9 in session 14.
# Measured and not taken (session 17, 10 mm/s, the same offsets as the 5/9 above): velocities redrawn
# uniformly in +-20 mm/s at 0.1/s with stops at 0.1/s 1/9 (at 0.02/s alone 3/9; at 0.1/s the speed is right
# within 2 s instead of 4.5 of 10 mm/s after 7 s, but the cloud spreads while the arm hides the hole), the
# search gated to contact (`search_tau: 3`) 1/9, the search samplers kept inside the prior's support 3/9,
# `sigma_v: 0.3e-3` 4/9; the baseline 4/9 the same day (docs/notes/session-17.md).
# The visual likelihood's Sigma_v 3 px instead of Publication 4's 10 px (session 18): the rendered detector
# finds a whole opening within 0.6 px (`tests/test_camera_render.py`), and the simulated camera is the model
# exactly; 10 px (5 mm at the hole) is a real camera's calibration. With 10 px the cloud, narrower than the
# likelihood, barely weighs its own particles, and the estimate of the carried hole lagged it by 13-20 mm
# when the arm hid it (traced, session 17-18). Measured (realtime, 3 runs per pair, after the stall rule of
# `AdaptivePathExecutor.stall_relative`): 10 mm/s 8/9 (square 2/3, round-in-square 3/3, round 3/3) against
# 5/9, and on nine further offsets 6/9 (1/3, 2/3, 3/3) against 1/9 (0/3, 0/3, 1/3); 2 mm/s 9/9 against 9/9.
# A real camera sets what its calibration gives.
# Stops (`ConstantVelocity.stop_rate` 0.2/s, session 13's value, session 19): at 10 mm/s the carried hole
# stops at 10.6 s, while the arm hides it; the constant-velocity prior ran on at 10 mm/s and the peg landed
# 30-45 mm off. Measured with the camera's calibration error (`PUB4_CAMERA_ERROR`), realtime, 3 runs per pair:
# 10 mm/s 9/9 against 5/9 without stops, and 6/9 against 4/9 on nine further offsets; 2 mm/s 7/9 against
# 8/9 and 6/9 against 6/9 (the hole never stops there; the runs took a mean 40 s against 28 s).
# The contact force at the pressure centre and sigma_tau = 1 Nm, as the locally guided grids (session 20):
# the moment of a peg held up by part of its face says on which side the support lies, and at the papers'
# 5 Nm it hardly counts (`tests/test_contact_force.py`). Measured (realtime, 3 runs per pair, rendered camera,
# the four sets of offsets of the stops above): 10 mm/s 8/9 and 7/9 against the stops' 6/9 and 9/9, 2 mm/s
# 8/9 and 8/9 against 6/9 and 7/9 (31/36 against 28/36). With the camera's fallback (no OSMesa) 9/9 on each.
# Starts (`ConstantVelocity.start_rate` 0.5/s within +-15 mm/s, in steps with a detection only; session 24),
# for the fast conveyor only (`PUB4_FAST`, the 10 mm/s rows: a program told the part may move at up to
# 15 mm/s): the random walk of sigma_v left the estimate of the hole carried at 10 mm/s at 3-5 mm/s after 5 s
# of detections, and once the arm hid it the hole ran 50-74 mm ahead of the estimate (traced, square peg).
# With starts the estimate's speed is 9-10 mm/s within 1 s of the hole starting. Session 17's starts in
# every step (above) spread the hidden hole's cloud, and so did starts at 0.5/s in every step today (the
# speed 9.3 -> 1.7 mm/s within 3 s of hiding): hence only in steps with a detection. Measured (realtime,
# 2 workers, rendered camera): square peg at 10 mm/s 9/10 and 7/10 (a second campaign, with the recovery
# below) against 5/10 without them (session 23); round-in-square at 10 mm/s 9/10 and 10/10. At 2 mm/s they
# cost: square peg 7/10 (three collapses, estimates 30-43 mm off in two failures) against 10/10 without
# them in the same session; round-in-square 9/10 and 6/10 against 8/10 and 8/10 (session 23). The same
# row differs by 3/10 between campaigns (realtime: which runs share the cores). The failures:
# `estimator_collapsed` with the estimate 113-165 mm off (the arm chasing a cloud that left while the peg hid the hole: the detector loses the opening once the peg's image
# covers its far rim, the peg ~50 mm from it; rendered and looked at), `no_progress` 58-62 mm from the goal,
# and force stops: round-in-square's four at 2 mm/s all came at the same pose, D 15 mm from the hole's
# centre, 4.8 mm above it, tilted 10 deg, the recorded contact force 40-55 N until D jumped 4.8 mm up within
# one 30 ms sample (2.4-2.8 kN peaks): a contact event of the simulation at that pose, not traced further.
# Every detection weighs (`occlusion_px` 0 instead of 100 px; session 25): the rendered detector now fits the
# opening's outline to the rim the peg leaves visible and refuses an opening bordering the robot's own
# silhouette (`CameraSensor._rim_fit`), so a detection near the peg's image is no longer a cut blob's biased
# centroid; the 100 px rule had thrown those away, and they are the ones that follow the hole while the peg
# approaches it. Measured (realtime, 2 workers, rendered camera, rows of 10, the same day): 10 mm/s square peg
# 9/10 three times (42.0-46.4 s), round-in-square 10/10 (27.3 s), round peg 10/10 (29.5 s) against 8/10 (46.5 s),
# 9/10 (39.6 s) and 7/10 (45.8 s) with whole openings only and the 100 px rule; 2 mm/s 10/10 on each pair
# (42.5, 32.1, 30.1 s). The rim fit gave 40-100 detections a run (2-6 s of images) the blob detector lost.
# The part's outer outline (session 26): with the peg right above the opening nothing of its rim shows, and the
# carried hole stopped there unseen (10.6 s at 10 mm/s): the estimate ran on at 10 mm/s, 25-45 mm past it within
# 3 s (traced, square peg). The detector now fits the block's outline on the same top face when the opening's
# rim is hidden (0.1-0.2 px at the rendered test poses) and keeps the hole in sight all the way down. Measured
# (realtime, 2 workers, rendered camera, with the square peg's untwist, `scenarios.SCENARIOS`): 10 mm/s
# square peg 10/10 (37.3 s), round-in-square 10/10 (27.3 s), round peg 10/10 (29.8 s), against 10/10 (41.5 s)
# for the square with the untwist alone the same day and 9/10 three times (42.0-46.4 s) in session 25; 2 mm/s
# 10/10 on each pair (37.6, 25.9, 26.8 s).
PUB4_ESTIMATOR = {"state": "constant-velocity", "sigma_d": 0.5e-3, "p_miss": 0.1, "reset_share": 0.1,
                  "occlusion_rule": "detection", "occlusion_px": 0.0, "sigma_f": 20.0, "sigma_px": 3.0,
                  "stop_rate": 0.2, "contact_application": "pressure", "sigma_tau": 1.0}
PUB4_FAST = {"start_rate": 0.5, "max_speed": 0.015}  # the estimator's additions for the 10 mm/s rows
# The simulated camera's calibration error (translation mm, rotation deg in the camera frame V), flexasm's
# choice for a hand-eye calibrated camera 1.5 m away: the calibrated model's ray through the hole's image
# misses it by 3.7 mm in the table plane (2.8, -2.3 mm), 6 px. Publication 4's camera was a real one, and
# with an ideal camera vision alone tracked the moving hole (3/3 at sigma_px 3, session 18); with this error
# vision alone 2/3, vision + touch 3/3 (session 19).
PUB4_CAMERA_ERROR = ((1.0, -1.0, 2.0), (0.05, 0.05, 0.0))
# No retries: lifting the peg out of a carried hole stopped the arm at the 200 N force limit (measured:
# 3 of 9 `--quick` runs, with estimates 0.3-1.1 mm off).
# One camera recovery (`InsertConfig.camera_recoveries`, session 24): a collapsed estimate sends the peg back
# to the start pose, where the camera sees the hole, instead of ending the run. Measured (realtime, 2 workers,
# rendered camera, with the starts above): round-in-square at 10 mm/s 10/10, three runs recovered (56.7-77.3 s),
# one of them the seed that had collapsed in the row before (9/10 without recoveries); it did not fire in
# the same campaign's square 10 mm/s (7/10) and round-in-square 2 mm/s (6/10) rows.
PUB4_SKILL = {"wait_steps": 25, "start_offset": (-0.12, 0.0, 0.08), "timeout_s": 90.0, "retries": 0,
              "camera_recoveries": 1}


# Publication 4's detector (Sec. 6.2): whole openings only (a blob's centre; no rim or outline fit, `track_s`
# 0) and its occlusion rule, a detection within 100 px of the held part's image thrown away (`occlusion_px`).
PUB4_DETECTOR_CAMERA = {"track_s": 0.0}
PUB4_DETECTOR_ESTIMATOR = {"occlusion_px": 100.0}
DETECTORS = ("flexasm", "publication-4")


def moving_hole_camera(calibration_error=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), detector: str = "flexasm"):
    """Publication 4's camera, 1.5 m from the hole; flexasm places it 35 deg off the vertical on the side away
    from the arm, which would otherwise hide the hole as soon as the peg approaches (measured with the camera
    straight above: no detection once the peg is within about 60 mm)."""
    from flexasm.sim.camera_sensor import CameraSensorConfig, looking_at
    from flexasm.sim.scenarios import TABLE_XY

    th = np.deg2rad(35.0)
    target = (TABLE_XY[0], TABLE_XY[1], 0.06)
    H_BV = looking_at((TABLE_XY[0] + 1.5 * np.sin(th), TABLE_XY[1], 0.06 + 1.5 * np.cos(th)), target)
    err_mm, err_deg = calibration_error
    if detector not in DETECTORS:
        from flexasm.errors import ConfigError

        raise ConfigError("detector", detector, f"must be one of {', '.join(DETECTORS)}")
    extra = PUB4_DETECTOR_CAMERA if detector == "publication-4" else {}
    return CameraSensorConfig(H_BV=H_BV, calibration_error_mm=tuple(err_mm), calibration_error_deg=tuple(err_deg),
                              **extra)


def moving_hole_cases(runs: int = 10, speeds=(0.002, 0.010), modalities: bool = True, quick: bool = False,
                      friction: float | None = None, camera_error=PUB4_CAMERA_ERROR) -> list[Case]:
    """Publication 4 Sec. 6: each pair with the hole carried at each speed (vision + touch), offsets drawn in
    +-5 mm; and the modality comparison (touch, vision, both; static and moving at 2 mm/s) on the round pair.
    camera_error: the camera's calibration error ((x, y, z) mm, (rx, ry, rz) deg); zeros: an ideal camera."""
    camera_error = tuple(tuple(float(v) for v in e) for e in camera_error)
    rng = np.random.default_rng(4)
    unc = ("uniform", (10e-3, 10e-3, 5e-3), (0.0, 0.0, 0.0))
    cases = []
    n = 1 if quick else runs
    for pair in MOVING_HOLE_PAIRS:
        for v in speeds[:1] if quick else speeds:
            for i in range(n):
                off = tuple(np.round(rng.uniform(-5.0, 5.0, 2), 2)) + (0.0,)
                cases.append(Case(f"{pair} {1e3 * v:.0f} mm/s", pair, off, "tilt-and-align", unc, seed=i,
                                  overrides=PUB4_SKILL, speed=v, camera=True,
                                  estimator={**PUB4_ESTIMATOR, **(PUB4_FAST if v > 0.005 else {})},
                                  camera_error=camera_error, friction=friction))
    if modalities:
        for moving in (False, True):
            for mod in ("touch", "vision", "both"):
                for i in range(1 if quick else 3):
                    off = tuple(np.round(rng.uniform(-5.0, 5.0, 2), 2)) + (0.0,)
                    est = {**PUB4_ESTIMATOR, "tactile": mod != "vision"}
                    cases.append(Case(f"modality {mod}, {'moving' if moving else 'static'}", MODALITY_PAIR, off,
                                      "tilt-and-align", unc, seed=50 + i, overrides=PUB4_SKILL, estimator=est,
                                      speed=0.002 if moving else 0.0, camera=mod != "touch",
                                      camera_error=camera_error, friction=friction))
        # The moving hole's camera rows again with Publication 4's detector, on the same offsets and seeds: the
        # paper's finding (vision alone fails once the peg hides the hole) is about that detector; flexasm's
        # keeps the hole in sight through the part's outline (session 26), so its vision alone may succeed.
        # Measured (session 27, realtime, 2 workers, rendered camera, seeds 50-52 and 60-65): Publication 4's
        # detector vision alone 0/9 (`no_progress` 60 mm above the goal, estimates 3.9-9.1 mm off), vision +
        # touch 3/3 (27.1 s); flexasm's vision alone 3/9, vision + touch 3/3 (session 26).
        cases += [replace(c, case=c.case.replace(", moving", ", moving, Publication 4's detector"),
                          detector="publication-4", estimator={**c.estimator, **PUB4_DETECTOR_ESTIMATOR})
                  for c in list(cases) if c.case in ("modality vision, moving", "modality both, moving")]
    return cases


def run_case(c: Case) -> dict:
    """One insertion; the JSON row of the experiment (ground truth enters only the evaluation)."""
    from dataclasses import replace

    from flexasm.errors import FlexasmError
    from flexasm.sim.insert_run import run_insertion
    from flexasm.sim.robot import TimingMode
    from flexasm.skills.insert import InsertConfig, Uncertainty

    base = InsertConfig(strategy=c.strategy)
    cfg = replace(base, estimator=replace(base.estimator, **c.estimator), **c.overrides)
    kind, pos, rot = c.uncertainty
    motion = camera = None
    if c.speed > 0:
        from flexasm.sim.environment import Carried

        motion = Carried(speed=c.speed)
    if c.camera:
        camera = moving_hole_camera(c.camera_error, c.detector)
    t0 = time.perf_counter()
    try:
        run, _, _ = run_insertion(c.scenario, c.offset_mm, cfg, Uncertainty(kind, tuple(pos), tuple(rot)),
                                  seed=c.seed, timing=TimingMode(c.timing), env_motion=motion, camera=camera,
                                  part_friction=c.friction, record=Path(c.record) if c.record else None)
    except FlexasmError as e:  # refused before the run (e.g. more uncertainty than the strategy handles)
        nan = float("nan")
        return {"case": c.case, "scenario": c.scenario, "strategy": c.strategy, "offset_mm": list(c.offset_mm),
                "seed": c.seed, "timing_mode": c.timing, "success": False, "outcome": "setup_failed",
                "reason": " ".join(str(e).split()), "execution_time_s": nan, "position_error_mm": nan,
                "rotation_error_deg": nan, "estimate_error_mm": nan, "max_contact_force_n": nan,
                "median_compute_ms": nan, "wall_s": time.perf_counter() - t0, "speed_mm_s": 1e3 * c.speed,
                "camera": "none", "recording": None}
    if c.record and run.success:  # only the failures are kept, for `flexasm estimate` and the plots
        shutil.rmtree(c.record, ignore_errors=True)
    return {"case": c.case, "scenario": c.scenario, "strategy": c.strategy, "offset_mm": list(c.offset_mm),
            "seed": c.seed, "timing_mode": run.timing_mode, "success": run.success, "outcome": run.outcome,
            "reason": run.reason, "execution_time_s": run.execution_time_s,
            "position_error_mm": run.final_position_error_mm, "rotation_error_deg": run.final_rotation_error_deg,
            "estimate_error_mm": run.estimate_error_mm, "max_contact_force_n": run.max_contact_force_n,
            "median_compute_ms": run.details["median_compute_ms"], "wall_s": time.perf_counter() - t0,
            "speed_mm_s": 1e3 * c.speed, "camera": run.details.get("camera_mode", "none"), "friction": c.friction,
            "camera_error": [list(e) for e in c.camera_error] if c.camera else None,
            "detector": c.detector if c.camera else None,
            "camera_detections": run.details.get("camera_detections", 0),
            "camera_rim_fits": run.details.get("camera_rim_fits", 0),
            "camera_outline_fits": run.details.get("camera_outline_fits", 0),
            "retries": run.details.get("retries", 0), "camera_recoveries": run.details.get("camera_recoveries", 0),
            "jams_found": run.details.get("jams_found", 0),
            "wedged_found": run.details.get("wedged_found", 0),
            "stall_checks": run.details.get("stall_checks", 0),
            "recording": c.record if c.record and not run.success else None}


def _init_worker(threads: int) -> None:
    import numba

    numba.set_num_threads(max(1, threads))


def recording_name(i: int, case: str) -> str:
    """One folder name for run i of a case: a case name such as "round-peg 2 mm/s" holds a path separator."""
    return f"{i:03d}-" + (re.sub(r"[^A-Za-z0-9._-]+", "-", case).strip("-") or "run")


def run_campaign(cases: list[Case], out: Path, workers: int | None = None, ray_address: str | None = None,
                 progress: Callable[[int, int], None] | None = None, record_failures: bool = False) -> list[dict]:
    """Run every case; each finished run is appended to out/runs.jsonl at once (an interrupted campaign keeps it).

    record_failures: every run is recorded into out/recordings/NNN-case (with Ray: on the machine that ran it),
    and the recordings of the successful runs are deleted; a failed run's row names its recording.
    """
    out.mkdir(parents=True, exist_ok=True)
    if record_failures:
        rec = out / "recordings"
        shutil.rmtree(rec, ignore_errors=True)  # a previous campaign's failures are not this one's
        cases = [replace(c, record=str(rec / recording_name(i, c.case))) for i, c in enumerate(cases)]
    partial = out / "runs.jsonl"
    partial.unlink(missing_ok=True)
    rows: list[dict] = []

    def done(row: dict) -> None:
        rows.append(row)
        with partial.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if progress:
            progress(len(rows), len(cases))

    if ray_address:
        try:
            import ray
        except ImportError:
            from flexasm.errors import ConfigError

            raise ConfigError("--ray-address", ray_address, "needs Ray: pip install 'flexasm[ray]'") from None
        ray.init(address=ray_address)
        remote = ray.remote(run_case)
        for row in ray.get([remote.remote(c) for c in cases]):
            done(row)
        return rows
    workers = workers or min(len(cases), os.cpu_count() or 1)
    if workers == 1:
        for c in cases:
            done(run_case(c))
    else:
        per = max(1, (os.cpu_count() or 1) // workers)
        with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(per,)) as pool:
            for row in pool.map(run_case, cases):
                done(row)
    return rows


def summarise(rows: list[dict], paper: dict, goals: dict) -> dict:
    summary = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        ok = [r for r in rs if r["success"]]
        summary[case] = {
            "runs": len(rs),
            "success_rate": len(ok) / len(rs),
            # Execution time and accuracy over the successful runs, as Table II reports them.
            "mean_execution_time_s": float(np.mean([r["execution_time_s"] for r in ok])) if ok else float("nan"),
            "mean_position_error_mm": float(np.mean([r["position_error_mm"] for r in ok])) if ok else float("nan"),
            "mean_estimate_error_mm": float(np.mean([r["estimate_error_mm"] for r in ok])) if ok else float("nan"),
            "outcomes": {o: sum(r["outcome"] == o for r in rs) for o in dict.fromkeys(r["outcome"] for r in rs)},
            "median_compute_ms": float(np.nanmedian([r["median_compute_ms"] for r in rs]))
            if any(np.isfinite(r["median_compute_ms"]) for r in rs) else float("nan"),
        }
    runs = [{k: r[k] for k in ("case", "success", "execution_time_s", "position_error_mm", "rotation_error_deg")}
            | {k: r[k] for k in r if k not in ("case", "success", "execution_time_s", "position_error_mm",
                                                "rotation_error_deg")} for r in rows]
    return {"simulated": True, "runs": runs, "summary": summary, "paper": paper, "goals": goals}


def write_json(result: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=2, default=float))
    os.replace(tmp, path)
