# Publication 5's round peg grid (+-20 mm sideways), Alg. 6 along T-bar with each step by Alg. 7
# (dissertation Sec. 3.6.2): `flexasm experiment locally-guided --strategy combined --case round`.
name: round-peg-combined
base: round-peg-1mm
uncertainty: {kind: uniform, position_mm: [20, 20, 5]}
strategy: combined
