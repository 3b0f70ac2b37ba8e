"""sim_bridge: a MAVLink quadrotor simulator standing in for the autopilot and the airframe."""

__version__ = "0.1.0"
