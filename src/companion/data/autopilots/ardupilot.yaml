# Bundled autopilot profile "ardupilot": ArduPilot Copter as DESIGN §5 measured it in its own SITL,
# configured without GPS (`autopilot: ardupilot` in a configuration file, or
# `sim-bridge --autopilot ardupilot`). Parameters boot with ArduPilot's defaults except where §5's
# SITL set them (no GPS, ARMING_CHECK 0); a companion sets GUID_OPTIONS, ATC_ANGLE_BOOST and
# GUID_TIMEOUT itself (PARAM_SET), as it must on a real ArduPilot.

autopilot:
  personality: ardupilot
  stream_rates:                  # Hz; a companion sets its own with SET_MESSAGE_INTERVAL
    attitude: 100.0
    local_position_ned: 30.0     # sent only with ardupilot.gps: true
    altitude: 0.0                # ArduPilot has no ALTITUDE message here
    global_position_int: 50.0    # without GPS the altitude's only message (relative_alt, 1 cm)
    heartbeat: 1.0
  offboard_loss_timeout: 3.0     # s, GUID_TIMEOUT: then it levels and holds altitude by itself
  offboard_loss_action: hold     # what ArduPilot does after GUID_TIMEOUT (the only choice here)
  motor_setpoint_timeout: 0.05   # s: motor commands (a simulator extension) are never held open-loop
  land_speed: 0.5                # m/s descent in LAND (LAND_SPEED 50 cm/s)
  land_disarm_delay: 1.0         # s on the ground in LAND before it disarms (its land detector)
  lockstep_resend_interval: 0.1  # s of wall time between resends of an unanswered tick
  lockstep_fallback_timeout: 0.5 # s of wall time without an answer, while armed, before real-time pacing
  setpoint_source: null          # {system: N, component: M} restricts setpoints to one source
  command_sources: null          # [{system: N, component: M}, ...] restricts commands and parameters
  rate_loop:
    # ArduPilot's inner loops (DESIGN §5): roll and pitch respond after about 18 ms with a first-order
    # gain of 120-200 1/s, yaw after about 120-125 ms with about 13-16 1/s.
    type: first_order
    # ATC_RATE_*_MAX are 0 (unlimited) on ArduPilot; bounded here so that garbage is still rejected.
    max_rate: {roll: 6.28, pitch: 6.28, yaw: 3.14}   # rad/s: 360, 360, 180 °/s
    first_order:
      gain: {roll: 160.0, pitch: 160.0, yaw: 14.5}      # 1/s
      delay: {roll: 0.018, pitch: 0.018, yaw: 0.122}    # s
    # Used when type is pid (the schema needs both): PX4's default gains.
    pid:
      roll: {p: 20.0, i: 10.0, d: 0.0, i_limit: 5.0}
      pitch: {p: 20.0, i: 10.0, d: 0.0, i_limit: 5.0}
      yaw: {p: 20.0, i: 10.0, d: 0.0, i_limit: 5.0}
  stabilizer:                    # its own level-and-hold (GUID_TIMEOUT, ALT_HOLD) and LAND, ArduPilot's gains
    attitude_gain: 4.5           # 1/s, ATC_ANG_RLL_P / ATC_ANG_PIT_P
    yaw_gain: 4.5                # 1/s, ATC_ANG_YAW_P
    max_tilt: 0.5236             # rad (30°, ANGLE_MAX 3000 cdeg)
    altitude_gain: 1.0           # 1/s, PSC_POSZ_P
    climb_rate_gain: 5.0         # 1/s, PSC_VELZ_P
    climb_rate_integral: 2.0     # 1/s², the vertical controller's integrator
    max_climb_rate: 2.5          # m/s, PILOT_SPEED_UP
    max_descent_rate: 1.5        # m/s, PILOT_SPEED_DN
  ardupilot:
    gps: false                   # DESIGN §5's SITL: SIM_GPS1_ENABLE 0, GPS1_TYPE 0, EK3 sources without GPS
    guid_options: 0              # GUID_OPTIONS; bit 3 (8) makes SET_ATTITUDE_TARGET's thrust a thrust
    atc_angle_boost: 1           # ATC_ANGLE_BOOST: thrust divided by cos(tilt)
    mot_thst_hover: null         # MOT_THST_HOVER; null: the vehicle's own (0.372), as MOT_HOVER_LEARN learns it
    arming_check: 0              # ARMING_CHECK as §5's SITL; 1 (ArduPilot's default) refuses: "PreArm: RC not found"
    disarm_delay: 10             # DISARM_DELAY, s armed on the ground before it disarms itself
    climb_rate_up: 2.5           # m/s, WPNAV_SPEED_UP 250 cm/s: thrust 1 as a climb rate
    climb_rate_down: 1.5         # m/s, WPNAV_SPEED_DN 150 cm/s: thrust 0 as a climb rate
