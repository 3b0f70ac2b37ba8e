# Bundled autopilot profile "px4": the PX4 the simulator plays by default (`autopilot: px4` in a
# configuration file, or `sim-bridge --autopilot px4`). A profile is one whole `autopilot` section.
# Calibrated against a real PX4 v1.16 SITL with its SIH quadrotor (DESIGN §5b): PX4's rate controller
# with its gyro filters and default gains, and its stream delivery on a 4 ms grid. The idealized PX4 the
# simulator played before is the profile "px4_ideal".

autopilot:
  personality: px4
  stream_rates:                  # Hz, as PX4's onboard link
    attitude: 100.0
    local_position_ned: 30.0
    altitude: 10.0
    global_position_int: 50.0
    heartbeat: 1.0
    odometry: 30.0               # ODOMETRY, EKF2's estimate with its reset_counter (PX4's onboard link)
  offboard_loss_timeout: 1.0     # s, PX4 COM_OF_LOSS_T
  offboard_loss_action: hold     # what the failsafe switches to: hold (AUTO.LOITER) or land
  motor_setpoint_timeout: 0.05   # s: motor commands are never held open-loop for longer
  land_speed: 0.5                # m/s descent in AUTO.LAND (PX4 MPC_LAND_SPEED)
  land_disarm_delay: 2.0         # s after touchdown (PX4 COM_DISARM_LAND)
  lockstep_resend_interval: 0.1  # s of wall time between resends of an unanswered tick
  lockstep_fallback_timeout: 0.5 # s of wall time without an answer, while armed, before real-time pacing
  setpoint_source: null          # {system: N, component: M} restricts setpoints to one source
  # How PX4 SITL really sends its streams (DESIGN §5b): estimates published on a 4 ms grid (attitude
  # every IMU sample, local position at each EKF update), the MAVLink loop once per step, sometimes not
  # at all or before that step's publications; PX4's send rule. A 250 Hz ATTITUDE request is ACCEPTED
  # and gives ~207 Hz with 4/8/12 ms gaps, 200 Hz ~119 Hz, 100 Hz ~97 Hz, LOCAL_POSITION_NED ~123 Hz.
  stream_delivery:
    step: 0.004                  # s, the SIH lockstep step and PX4's scheduling grid
    attitude_publish: 0.004      # s, vehicle_attitude (EKF2 output predictor, every IMU sample)
    position_publish: 0.008      # s, vehicle_local_position (EKF2 filter updates)
    skip_probability: 0.1        # the MAVLink loop does not run in a step
    late_probability: 0.1        # it runs before that step's publications
    main_loop_delay: 0.0015      # s, MAVLink main loop delay (a stream is due 0.3 of it early)
  command_sources: null          # [{system: N, component: M}, ...] restricts commands and parameters
  rate_loop:
    type: px4
    max_rate: {roll: 3.84, pitch: 3.84, yaw: 3.49}   # rad/s: 220, 220, 200 °/s as PX4
    # Used when type is pid (the idealized loop of px4_ideal): PID on the true body-rate error; the
    # output is an angular acceleration (rad/s² per rad/s), turned into torque with the vehicle's inertia.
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
    # type px4: PX4 v1.16's rate controller (mc_rate_control, defaults), on normalized torque, flying
    # the gyro after PX4's filters; a torque of 1 is the airframe's authority (sim_bridge.px4_rate_control).
    px4:
      roll: {p: 0.15, i: 0.2, d: 0.003, k: 1.0, ff: 0.0, i_limit: 0.3}    # MC_ROLLRATE_*, MC_RR_INT_LIM
      pitch: {p: 0.15, i: 0.2, d: 0.003, k: 1.0, ff: 0.0, i_limit: 0.3}   # MC_PITCHRATE_*, MC_PR_INT_LIM
      yaw: {p: 0.2, i: 0.1, d: 0.0, k: 1.0, ff: 0.0, i_limit: 0.3}        # MC_YAWRATE_*, MC_YR_INT_LIM
      imu_rate_hz: 250.0         # gyro sampled and controller run: the SIH step in SITL
      gyro_rate_max_hz: 800.0    # IMU_GYRO_RATEMAX
      gyro_cutoff: 40.0          # Hz, IMU_GYRO_CUTOFF (2nd-order Butterworth)
      dgyro_cutoff: 30.0         # Hz, IMU_DGYRO_CUTOFF (D term)
      yaw_torque_cutoff: 2.0     # Hz, MC_YAW_TQ_CUTOFF
  stabilizer:                    # the simulator's own hold (AUTO.LOITER) and land, PX4-like gains
    attitude_gain: 6.5           # 1/s, MC_ROLL_P / MC_PITCH_P
    yaw_gain: 2.8                # 1/s, MC_YAW_P
    max_tilt: 0.5236             # rad (30°)
    altitude_gain: 1.0           # 1/s, MPC_Z_P
    climb_rate_gain: 4.0         # 1/s, MPC_Z_VEL_P_ACC
    climb_rate_integral: 2.0     # 1/s², MPC_Z_VEL_I_ACC
    max_climb_rate: 3.0          # m/s, MPC_Z_VEL_MAX_UP
    max_descent_rate: 1.0        # m/s, MPC_Z_VEL_MAX_DN
