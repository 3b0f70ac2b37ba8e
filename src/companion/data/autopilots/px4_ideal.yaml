# Bundled autopilot profile "px4_ideal": the idealized PX4 the simulator played before it was
# calibrated against a real PX4 v1.16 (DESIGN §5b): fast PID rate loop, streams at the asked rate.
# Kept by name (`autopilot: px4_ideal`, `sim-bridge --autopilot px4_ideal`) so that figures measured on
# it can be measured again.

autopilot:
  personality: px4
  stream_rates:                  # Hz, as PX4's onboard link
    attitude: 100.0
    local_position_ned: 30.0
    altitude: 10.0
    global_position_int: 50.0
    heartbeat: 1.0
    odometry: 30.0               # ODOMETRY, the attitude estimate; no estimator here: reset_counter stays 0, covariances NaN
  offboard_loss_timeout: 1.0     # s, PX4 COM_OF_LOSS_T
  offboard_loss_action: hold     # what the failsafe switches to: hold (AUTO.LOITER) or land
  motor_setpoint_timeout: 0.05   # s: motor commands are never held open-loop for longer
  land_speed: 0.5                # m/s descent in AUTO.LAND (PX4 MPC_LAND_SPEED)
  land_disarm_delay: 2.0         # s after touchdown (PX4 COM_DISARM_LAND)
  lockstep_resend_interval: 0.1  # s of wall time between resends of an unanswered tick
  lockstep_fallback_timeout: 0.5 # s of wall time without an answer, while armed, before real-time pacing
  setpoint_source: null          # {system: N, component: M} restricts setpoints to one source
  command_sources: null          # [{system: N, component: M}, ...] restricts commands and parameters
  rate_loop:
    type: pid
    max_rate: {roll: 3.84, pitch: 3.84, yaw: 3.49}   # rad/s: 220, 220, 200 °/s as PX4
    # PID on the body-rate error; the output is an angular acceleration (rad/s² per rad/s),
    # turned into torque with the vehicle's inertia.
    pid:
      roll: {p: 20.0, i: 10.0, d: 0.0, i_limit: 5.0}
      pitch: {p: 20.0, i: 10.0, d: 0.0, i_limit: 5.0}
      # The allocator cancels the rotors' acceleration reaction on yaw (flight_control.Allocator),
      # so yaw is a plain integrator to the loop and takes the same gains.
      yaw: {p: 20.0, i: 10.0, d: 0.0, i_limit: 5.0}
    # Used when type is first_order; the values are the default PID's first-order equivalent
    # (benchmarks/identify_rate_loop.py, a 0.5 rad/s step test with the motor lag in the way).
    first_order:
      gain: {roll: 30.3, pitch: 30.3, yaw: 21.4}      # 1/s
      delay: {roll: 0.0195, pitch: 0.0195, yaw: 0.0013}   # s
  stabilizer:                    # the simulator's own hold (AUTO.LOITER) and land, PX4-like gains
    attitude_gain: 6.5           # 1/s, MC_ROLL_P / MC_PITCH_P
    yaw_gain: 2.8                # 1/s, MC_YAW_P
    max_tilt: 0.5236             # rad (30°)
    altitude_gain: 1.0           # 1/s, MPC_Z_P
    climb_rate_gain: 4.0         # 1/s, MPC_Z_VEL_P_ACC
    climb_rate_integral: 2.0     # 1/s², MPC_Z_VEL_I_ACC
    max_climb_rate: 3.0          # m/s, MPC_Z_VEL_MAX_UP
    max_descent_rate: 1.0        # m/s, MPC_Z_VEL_MAX_DN
