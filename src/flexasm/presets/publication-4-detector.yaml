# Publication 4 with the paper's own detector (Sec. 6.2): whole openings only, and a detection within 100 px
# of the held part's image thrown away. The camera side of the detector (no rim or outline fit) is
# `moving_hole_camera(detector="publication-4")`.
extends: publication-4
name: publication-4-detector
estimator:
  vision:
    occlusion_px: 100.0                 # px, Pub. 4 Sec. 6.2
