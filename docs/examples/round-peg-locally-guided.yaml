# Publication 5's round peg (79 mm in 80 mm, `round-peg-1mm`), locally guided from +-20 mm sideways, with the
# settings of `flexasm experiment locally-guided --case round` (the reasons and measurements are in
# docs/decisions.md; tests/test_insert_skill.py keeps the two the same).
#
#   flexasm insert --scenario docs/examples/round-peg-locally-guided.yaml --offset 10,-10,0
name: round-peg-locally-guided
base: round-peg-1mm
true_offset: {xyz_mm: [10, -10, 0]}     # simulation only; --offset replaces it
uncertainty: {kind: uniform, position_mm: [20, 20, 5]}
strategy: locally-guided
estimator:
  contact_application: pressure         # the contact force at the centre of pressure of the penetrating points
  sigma_tau: 1.0                        # Nm
  sigma_f: 20.0                         # N, the force magnitude fitted around k_C d
  support_margin: 0.005                 # m, the prior's support 5 mm wider in x and y
skill:
  oscillation:                          # rock the peg on the face: its support's hull shows where the hole is
    amplitude: [3.0, 3.0, 0.0, 2.0, 2.0, 0.0]   # N, Nm
    frequency: [1.5, 2.0, 0.0, 3.0, 2.8, 0.0]   # Hz
  verify_s: 0.3                         # s, each push of the check by feel
  guide_force: 20.0                     # N, how hard the local step presses the peg on the face
  filter_rate_hz: 10.0                  # Hz, filter steps (not one per measurement: the cloud settles slower)
