# PX4 SIH's default quadrotor X (PX4 v1.16, src/modules/simulation/simulator_sih, airframe
# 10040_sihsim_quadx), as DESIGN §5b gives it, for `sim-bridge --config sih_vehicle.yaml`: the vehicle
# the real PX4 was flown with, so that the same companion flight can be flown against both.
# SI units throughout. The companion keeps its own file (the paper's model): in the rates output its
# mass and inertia cancel out of the setpoint; the rate loop and the hover thrust do not.

vehicle:
  mass: 1.0                      # kg, SIH_MASS
  inertia: {xx: 0.025, yy: 0.025, zz: 0.030}   # kg·m², SIH_IXX, SIH_IYY, SIH_IZZ
  rotor_inertia: 0.0             # SIH models no rotor inertia (no J_z·Ω̇ reaction)
  arm_length: 0.2828             # m, centre to rotor: the rotors sit at x, y = ±0.2 (SIH_L_ROLL, SIH_L_PITCH)
  # Thrust up to 5 N per rotor (SIH_T_MAX) and yaw torque up to 0.1 N·m (SIH_Q_MAX) at Ω_max:
  # b·Ω_max² = 5 N and d·Ω_max² = 0.1 N·m with Ω_max = 1000 rad/s (SIH has no rotor speed; the
  # value only scales b and d).
  thrust_coefficient: 5.0e-6     # N·s²
  torque_coefficient: 1.0e-7     # N·m·s²
  gravity: 9.81
  # PX4's quad X numbering as SIH mixes it: roll L·T·(−u1 + u2 + u3 − u4), pitch L·T·(u1 − u2 + u3 − u4),
  # yaw Q·(u1 + u2 − u3 − u4) (ccw rotors give +yaw, DESIGN §2).
  rotors:
    - {x: 0.2, y: 0.2, spin: ccw}     # 1 front right
    - {x: -0.2, y: -0.2, spin: ccw}   # 2 rear left
    - {x: 0.2, y: -0.2, spin: cw}     # 3 front left
    - {x: -0.2, y: 0.2, spin: cw}     # 4 rear right
  omega_min: 0.0
  omega_max: 1000.0
  motor_time_constant: 0.05      # s, SIH_T_TAU (SIH lags the thrust; here the rotor speed lags)

# The calibrated PX4 v1.16 (rate controller with its filters, stream delivery): data/autopilots/px4.yaml.
autopilot: px4

sim:
  physics_rate_hz: 1000
  seed: 0
  sensors:
    # rad: ATTITUDE's angles are PX4's estimate, the attitude integrated from the gyro PX4 flies on
    # (SIH's noise), pulled toward the truth in about 1 s (EKF2's corrections; chosen between the 0.5 s
    # and 2 s flown, which put the companion's roll deviation at 1.9° and 1.6°), plus 0.001 rad of noise
    attitude: {noise_std: 0.001, bias: 0.0, latency: 0.0, dropout: 0.0, estimate_time_constant: 1.0}
    # rad/s per IMU sample, before PX4's gyro filter: SIH's gyro noise, 0.01 disarmed and per axis
    # (0.14, 0.07, 0.03) once armed (ATTITUDE's rates in the hover then show 0.03-0.09 rad/s)
    rates: {noise_std: 0.01, bias: 0.0, flying_noise_std: {roll: 0.14, pitch: 0.07, yaw: 0.03}}
    altitude: {noise_std: 0.005, bias: 0.0, latency: 0.0, dropout: 0.0}   # m
  drag:                          # SIH: first-order drag SIH_KDV·v and angular damper SIH_KDW·ω, no quadratic term
    enabled: true
    air_density: 1.225
    area: 0.05
    cx: 0.0
    cz: 0.0
    linear: 1.0                  # N·s/m, SIH_KDV
    angular: 0.025               # N·m·s/rad, SIH_KDW
  wind: [0.0, 0.0, 0.0]
  disturbance_torque: [0.0, 0.0, 0.0]
  initial: {altitude: 0.0, yaw: 0.0}
  limits:
    flyaway_distance: 1000.0
    max_speed: 100.0
    max_body_rate: 50.0
  motor_update_interval: 0.004   # s: SIH steps its motor lag by forward Euler once per 4 ms step
  hover_thrust_param: 0.5        # MPC_THR_HOVER as PX4 SIH ships it; the physics hovers at m·g/(4·5 N) = 0.4905
