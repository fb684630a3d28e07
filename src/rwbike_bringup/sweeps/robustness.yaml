# rwbike sweep robustness: how the three strategies stand model errors between their
# design model (the paper preset) and the plant, from tilts up to near the limit.
# `rwbike sweep robustness --out DIR` runs it; docs/recoverability.md explains the keys.
name: robustness
description: >-
  Monte-Carlo over the initial tilt (1-3 deg) and tilt rate, and plant errors of +-20 %
  in mass and inertia and +-10 % in the motor constants, for LQR, LMPC and NMPC with ideal
  and IMU sensing.
mode: monte_carlo
samples: 20              # draws; each one runs with every strategy and sensing: 120 cases
seed: 20260311           # root of numpy.random.SeedSequence (draws and IMU noise)
preset: paper            # the controllers' design model; the plant is this with the errors
voltage_limit_v: 12.0
duration_s: 6.0
strategies: [lqr, lmpc, nmpc]
sensing: [ideal, imu]
initial_state:
  tilt_deg: {min: 1.0, max: 3.0}
  tilt_rate_deg_s: {min: -2.0, max: 2.0}
  wheel_speed_rad_s: 0.0
model_errors:            # plant value = model value x (1 + error)
  bike_mass_kg: {min: -0.2, max: 0.2}
  pivot_inertia_kgm2: {min: -0.2, max: 0.2}
  wheel_inertia_kgm2: {min: -0.2, max: 0.2}
  torque_constant_nm_per_a: {min: -0.1, max: 0.1}
  back_emf_constant_vs_per_rad: {min: -0.1, max: 0.1}
  motor_resistance_ohm: {min: -0.1, max: 0.1}
