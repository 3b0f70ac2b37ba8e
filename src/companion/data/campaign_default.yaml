# The default robustness campaign (DESIGN §6), for `companion campaign` (`--spec FILE` replaces it).
# Each flight draws every parameter below from its distribution, from a generator seeded by
# (seed, flight id): a flight is the same whatever batch or worker flies it. The companion keeps its
# configuration (its model); the simulated vehicle, sensors, environment and rate loop get the draws.
#
# A parameter is {dist: uniform | log_uniform, low: X, high: Y}. "scale" parameters multiply the
# value of the configuration; the others are absolute (SI: s, m/s, N·m). A parameter left out is not
# varied. Names: see docs/evaluation.md (or a wrong name's error message).
seed: 0
flights: 1000            # default of --flights
batch_size: auto         # flights per Parquet part file (auto: about 4 files per worker, at most 25)
output: rates            # the companion's output: rates (what flies on a real PX4) or motors
law: hgo                 # controller.law of the flights
scenario: null           # scenario YAML; null = the bundled one
success:                 # a flight succeeds when upright, no failsafe, and within these of the reference model
  max_tilt_deg: 30.0
  roll_pitch_deg: 2.0
  yaw_deg: 3.0
  altitude_m: 0.3
parameters:
  mass_scale: {dist: uniform, low: 0.8, high: 1.2}
  inertia_xx_scale: {dist: uniform, low: 0.8, high: 1.2}
  inertia_yy_scale: {dist: uniform, low: 0.8, high: 1.2}
  inertia_zz_scale: {dist: uniform, low: 0.8, high: 1.2}
  thrust_coefficient_scale: {dist: uniform, low: 0.9, high: 1.1}    # b
  torque_coefficient_scale: {dist: uniform, low: 0.9, high: 1.1}    # d
  motor_time_constant: {dist: uniform, low: 0.010, high: 0.040}     # s
  omega_max_scale: {dist: uniform, low: 0.95, high: 1.05}
  noise_scale: {dist: log_uniform, low: 0.5, high: 5.0}             # × every sensor's σ
  latency: {dist: uniform, low: 0.0, high: 0.020}                   # s, attitude and altitude
  dropout: {dist: uniform, low: 0.0, high: 0.05}                    # probability, attitude and altitude
  wind_speed: {dist: uniform, low: 0.0, high: 3.0}                  # m/s, horizontal
  wind_direction_deg: {dist: uniform, low: 0.0, high: 360.0}        # from north, clockwise
  disturbance_torque: {dist: uniform, low: 0.0, high: 0.05}         # N·m, in a random body direction
  rate_loop_gain_scale: {dist: uniform, low: 0.7, high: 1.3}        # rates output: × the companion's model
  rate_loop_delay: {dist: uniform, low: 0.0, high: 0.030}           # s, rates output
