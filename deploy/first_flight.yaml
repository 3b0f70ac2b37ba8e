# A first flight (docs/deployment.md): a 1 m takeoff, small roll and pitch doublets, then land.
# Degrees for angles, metres up for altitude, seconds from arming (docs/usage.md, Scenarios).
duration: 20.0
segments:
  - {at: 0.0, channel: altitude, kind: step, to: 1.0}   # takeoff; the hover until 8 s measures hover thrust
  - {at: 8.0, channel: roll, kind: step, to: 3.0}
  - {at: 10.0, channel: roll, kind: step, to: -3.0}
  - {at: 12.0, channel: roll, kind: step, to: 0.0}
  - {at: 14.0, channel: pitch, kind: step, to: 3.0}
  - {at: 16.0, channel: pitch, kind: step, to: -3.0}
  - {at: 18.0, channel: pitch, kind: step, to: 0.0}
