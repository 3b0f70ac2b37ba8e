"""`companion identify`: take off, identify the autopilot's rate loop in the hover, land (issue 7).

The identification of `companion run --identify` without a scenario: per axis a train of rate
doublets (``controller.identification``), a least-squares fit of the first-order-plus-delay model
(gain k, delay τ) to the ATTITUDE angles, each fit accepted or refused (poor, or on the edge of the
sane bounds). The model is printed, written to the summary (with ``--log``) and as a
``controller.rate_loop_model`` snippet to paste into a configuration file (``--out``). Exit codes
are `companion run`'s (DESIGN §3a): 0 when flown and landed, whether or not every fit was accepted
(the output says which were).
"""

from __future__ import annotations

import argparse
import signal

from companion.runtime.run_command import DEFAULT_IDENTIFY_ALTITUDE, add_flight_flags, build_flight, print_summary

DEFAULT_OUT = "rate_loop_model.yaml"


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Register the flags of `companion identify` (`companion run`'s connection and configuration flags)."""
    parser.description = (
        "Take off in the autopilot's offboard/guided mode, hover, fly small body-rate doublets on roll, pitch "
        "and yaw (controller.identification: amplitude, length, cycles), fit the autopilot's rate loop per "
        "axis from every ATTITUDE sample at its time_boot_ms, as first order (gain k 1/s) and as second "
        "order (natural frequency, damping), each with a delay and a drift term, and keep the form that "
        "predicts held-out doublet cycles better, land. Prints the model and writes it as a "
        "controller.rate_loop_model snippet. A fit is refused, and the configured values kept for that "
        "axis, when it predicts the held-out cycles poorly against the angle's noise in the hover, when "
        "its parameters spread over the cycles, when the configured model predicts them clearly better, "
        "when the doublets did not move the angle, or when it lies on the edge of the sane bounds "
        "(controller.identification's thresholds). Rates output and the hgo law only. Exit codes as "
        "`companion run`.")
    add_flight_flags(parser)
    parser.add_argument("--altitude", dest="identify_altitude", type=float, metavar="M",
                        default=DEFAULT_IDENTIFY_ALTITUDE,
                        help=f"m up from the takeoff point to hover at (default {DEFAULT_IDENTIFY_ALTITUDE:g})")
    parser.add_argument("--out", metavar="FILE", default=DEFAULT_OUT,
                        help=f"where the controller.rate_loop_model snippet goes (default {DEFAULT_OUT})")
    parser.set_defaults(scenario=None, duration=None, identify=False)


def run(args: argparse.Namespace) -> int:
    """Entry point of `companion identify`; returns the exit status (DESIGN §3a)."""
    flight = build_flight(args, fly_scenario=False)
    previous = {sig: signal.signal(sig, flight.request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = flight.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print_summary(flight, result)
    ident = result.summary.get("identification") or {}
    if ident.get("snippet"):
        print(ident["snippet"], end="", flush=True)
    return result.code
