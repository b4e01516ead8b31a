# Publication 4 with the hole carried at 10 mm/s: the program is told the part may start moving at up to
# 15 mm/s ("Stops and starts of a moving part" in docs/decisions.md).
extends: publication-4
name: publication-4-fast
estimator:
  motion:
    start_rate: 0.5                     # 1/s, in steps with a camera detection
    max_speed_mm_s: 15
