# The bundled scenario (DESIGN §3a), as the paper's Figures 3-5: takeoff to 2 m, then separate
# 10° roll, pitch and yaw steps and returns, then land. Times in s from arming; angles in degrees
# (yaw relative to the heading at takeoff); altitude in metres up from the takeoff point.
# Doublets (+10°, −10°, 0) leave little sideways speed: there is no position loop, and a single
# 10° step held for 6 s would leave about 10 m/s.
duration: 44.0
segments:
  - {at: 0.0, channel: altitude, kind: step, to: 2.0}    # takeoff; the hover until 8 s measures hover thrust
  - {at: 8.0, channel: roll, kind: step, to: 10.0}
  - {at: 12.0, channel: roll, kind: step, to: -10.0}
  - {at: 16.0, channel: roll, kind: step, to: 0.0}
  - {at: 20.0, channel: pitch, kind: step, to: 10.0}
  - {at: 24.0, channel: pitch, kind: step, to: -10.0}
  - {at: 28.0, channel: pitch, kind: step, to: 0.0}
  - {at: 32.0, channel: yaw, kind: step, to: 10.0}
  - {at: 38.0, channel: yaw, kind: step, to: 0.0}
