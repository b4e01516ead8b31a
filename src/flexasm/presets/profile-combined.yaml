# Publication 5's profile grid (Gaussian, sigma 2 mm), Alg. 6 with each step by Alg. 7:
# `flexasm experiment locally-guided --strategy combined --case profile`.
name: profile-combined
base: profile-fixture
uncertainty: {kind: gaussian, position_mm: [2, 2, 2]}
strategy: combined
