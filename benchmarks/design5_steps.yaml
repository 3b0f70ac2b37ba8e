# DESIGN §5's kind of flight: takeoff, then separate 10° roll, pitch and yaw steps, each returned to
# level after 6 s (every step is 10° and starts from a settled vehicle). The bundled scenario's
# doublets reverse roll and pitch from +10° to −10°, a 20° step, which doubles their deviation.
# Used by benchmarks/ardupilot_personality.py and tests/test_sim_ardupilot.py.
duration: 44.0
segments:
  - {at: 0.0, channel: altitude, kind: step, to: 2.0}
  - {at: 8.0, channel: roll, kind: step, to: 10.0}
  - {at: 14.0, channel: roll, kind: step, to: 0.0}
  - {at: 20.0, channel: pitch, kind: step, to: 10.0}
  - {at: 26.0, channel: pitch, kind: step, to: 0.0}
  - {at: 32.0, channel: yaw, kind: step, to: 10.0}
  - {at: 38.0, channel: yaw, kind: step, to: 0.0}
