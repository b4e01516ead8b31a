# Publication 5's round peg (79 mm in 80 mm, `round-peg-1mm`), locally guided from +-20 mm sideways
# (Table I: uniform 40 x 40 x 10 mm). The experiment `flexasm experiment locally-guided --case round` runs
# this file on its grid; the reasons for each setting are in docs/decisions.md.
#
#   flexasm insert --scenario round-peg-locally-guided --offset 10,-10,0
name: round-peg-locally-guided
base: round-peg-1mm
true_offset: {xyz_mm: [10, -10, 0]}     # simulation only; --offset replaces it
uncertainty: {kind: uniform, position_mm: [20, 20, 5]}
strategy: locally-guided
estimator:
  touch:
    contact_application: pressure       # "Where the contact force acts"
    sigma_tau: 1.0                      # Nm, "Torque noise of 1 Nm"
    sigma_f: 20.0                       # N, "Force magnitude fitted around k_C d"
  prior:
    support_margin_mm: 5                # "Prior support and support_margin"
skill:
  control:
    oscillation:                        # "Oscillation of the round peg": the support's hull shows where the hole is
      amplitude: [3.0, 3.0, 0.0, 2.0, 2.0, 0.0]   # N, Nm
      frequency: [1.5, 2.0, 0.0, 3.0, 2.8, 0.0]   # Hz
    filter_rate_hz: 10.0                # Hz, "Filter rate"
  local:
    guide_force: 20.0                   # N, "Guide force"
  feel:
    dwell_s: 0.3                        # s, each push of the check by feel ("Check by feel: lateral pushes")
