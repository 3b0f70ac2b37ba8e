"""The MAVLink runtime that flies the vehicle: link, loop, flight sequence, logs, subcommands.

Everything here is a thin adapter around the pure control core (:mod:`companion.core`): sockets,
clocks and files live in this package, the control law does not.
"""

# Exit statuses of `companion run` (DESIGN §3a).
EXIT_OK = 0
EXIT_START = 1
EXIT_USAGE = 2
EXIT_LINK = 3
EXIT_MODE = 4
EXIT_ENVELOPE = 5
EXIT_LOG = 6          # flown and landed, but the log is incomplete
EXIT_INTERRUPTED = 130
