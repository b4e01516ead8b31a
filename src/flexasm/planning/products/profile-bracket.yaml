# One angle bracket screwed onto a profile: a slot nut in the profile's top slot, the bracket over it, one
# screw. The smallest product that takes every tool of the build cell (nut tool, gripper, screwdriver).
version: 1
name: profile-bracket
base: P1
parts:
  - {name: P1, type: profile, length_mm: 240, pose: {xyz_m: [-0.02, 0.0, 0.0], rpy_deg: [90, 0, 90]}}
  - {name: B1, type: angle_bracket, pose: {xyz_m: [0.02, 0.0, 0.02]}}
  - {name: N1, type: slot_nut, pose: {xyz_m: [0.04, 0.0, 0.0154], rpy_deg: [180, 0, 0]}}
  - {name: S1, type: screw, pose: {xyz_m: [0.04, 0.0, 0.0265], rpy_deg: [180, 0, 0]}}
connections:
  - {screw: S1, bracket: B1, nut: N1, profile: P1}
