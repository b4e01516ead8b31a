# Publication 4 (Table 1): the hole carried on the table, the fixed camera's detections fused with touch;
# the round pair P_o of the modality comparison. `flexasm experiment moving-hole` runs this file for each
# pair at 2 mm/s (10 mm/s: publication-4-fast). Reasons for flexasm's additions: docs/decisions.md.
name: publication-4
base: round-peg
uncertainty: {kind: uniform, position_mm: [10, 10, 5]}
strategy: tilt-and-align
estimator:
  state: constant-velocity              # Pub. 4 Alg. 1
  touch:
    sigma_d_mm: 0.5                     # Pub. 4 Table 1
    sigma_f: 20.0                       # N, "Force magnitude fitted around k_C d"
    contact_application: pressure       # "Where the contact force acts"
    sigma_tau: 1.0                      # Nm, "Torque noise of 1 Nm"
  vision:
    p_miss: 0.1                         # "Negative visual information and sensor resetting"
    reset_share: 0.1
    occlusion_rule: detection           # "Occlusion rule for detections"
    occlusion_px: 0.0                   # px: every detection weighs ("Hole detector")
    sigma_px: 3.0                       # px, "Visual likelihood of 3 px"
  motion:
    stop_rate: 0.2                      # 1/s, "Stops and starts of a moving part"
skill:
  timeout_s: 90.0
  start:
    wait_steps: 25                      # Pub. 4: the peg starts moving at step 25
    offset_mm: [-120, 0, 80]            # away from the hole, so that the camera sees it first
  retry:
    retries: 0                          # lifting the peg out of a carried hole meets the force limit
    camera_recoveries: 1                # "Camera recoveries"
