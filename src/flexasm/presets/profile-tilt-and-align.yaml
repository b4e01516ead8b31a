# Publication 5's profile grid (Gaussian, sigma 2 mm) with tilt-and-align:
# `flexasm experiment locally-guided --strategy tilt-and-align --case profile`.
name: profile-tilt-and-align
base: profile-fixture
uncertainty: {kind: gaussian, position_mm: [2, 2, 2]}
strategy: tilt-and-align
