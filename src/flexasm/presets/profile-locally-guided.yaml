# Publication 5's profile in the Publication 2 fixture, locally guided (Table I: Gaussian, sigma 2 mm):
# `flexasm experiment locally-guided --case profile`. Reasons: docs/decisions.md.
name: profile-locally-guided
base: profile-fixture
uncertainty: {kind: gaussian, position_mm: [2, 2, 2]}
strategy: locally-guided
estimator:
  touch:
    contact_application: pressure       # "Where the contact force acts"
    sigma_tau: 1.0                      # Nm, "Torque noise of 1 Nm"
    sigma_f: 20.0                       # N, "Force magnitude fitted around k_C d"
