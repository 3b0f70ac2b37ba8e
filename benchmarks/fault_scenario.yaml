# The short scenario of the fuzz and fault-matrix runs (benchmarks/fuzz_mavlink.py,
# benchmarks/fault_matrix.py, tests/test_fuzz_processes.py, tests/test_faults_matrix.py): the takeoff
# step to 2 m, one +10° roll step at 4 s and back at 7 s, then land. Times in s from arming.
duration: 10.0
segments:
  - {at: 0.0, channel: altitude, kind: step, to: 2.0}
  - {at: 4.0, channel: roll, kind: step, to: 10.0}
  - {at: 7.0, channel: roll, kind: step, to: 0.0}
