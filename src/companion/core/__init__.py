"""Pure control core: linear model, design, observer, control law, mixer and the step object.

No sockets, threads, clocks or files in this package: the MAVLink runtime, the unit tests and the
in-process closed loop all drive the same :class:`~companion.core.controller.AttitudeController`.
"""
