# Publication 5's round peg grid (+-20 mm sideways) with tilt-and-align (Publication 4's T-bar):
# `flexasm experiment locally-guided --strategy tilt-and-align --case round`. Reasons: docs/decisions.md.
name: round-peg-tilt-and-align
base: round-peg-1mm
uncertainty: {kind: uniform, position_mm: [20, 20, 5]}
strategy: tilt-and-align
estimator:
  prior:
    support_margin_mm: 5                # "Prior support and support_margin"
skill:
  control:
    filter_rate_hz: 6.67                # Hz, every 0.15 s as Publication 3 ("Filter rate")
  path:
    walk_blocked: true                  # "Walking a blocked path"
