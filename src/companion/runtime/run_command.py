"""`companion run`: fly the vehicle over MAVLink with the HGO controller (issue 4).

Flags override the configuration file; the defaults are DESIGN §3's (listen on udpin:0.0.0.0:14540,
output rates, clock auto). Progress goes to stderr, the summary table to stdout at exit.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path
from typing import Any

from companion.config import Config, ConfigError, load_config, parse_override_items
from companion.config.command_line import add_config_flag
from companion.config.output_paths import check_output_file
from companion.core.design import validate
from companion.core.laws import build_runtime_law
from companion.runtime.flight import Flight, FlightResult, RunSettings
from companion.runtime.flight_log import FlightLog, log_paths, snippet_path
from companion.runtime.identify import SWAP_SETTLE, IdentifyPhase, doublet_config
from companion.runtime.link import LinkIds, MavLink, read_signing_key
from companion.runtime.summary import deviation_lines
from companion.scenario import Scenario, load_scenario

DEFAULT_URL = "udpin:0.0.0.0:14540"
MIN_IDENTIFY_ALTITUDE = 0.5      # m: a scenario that takes off lower identifies at the default
DEFAULT_IDENTIFY_ALTITUDE = 1.5  # m up


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Register the flags of `companion run`."""
    add_flight_flags(parser)
    parser.add_argument("--scenario", metavar="FILE", help="scenario YAML (default: the bundled one)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="fly the scenario for S seconds (default: its own duration), then land")
    parser.add_argument("--identify", action="store_true",
                        help="rates output: after takeoff, identify the autopilot's rate loop in the hover (rate "
                             "doublets per axis; first or second order with a delay per axis, the form that predicts "
                             "held-out doublets better; a refused fit keeps the configured model: `companion identify "
                             "--help` says when), then fly the scenario with the identified model "
                             "(controller.identification)")
    parser.add_argument("--identify-altitude", type=float, metavar="M",
                        help="m up to hover at for --identify (default: the scenario's takeoff altitude)")


def add_flight_flags(parser: argparse.ArgumentParser) -> None:
    """The flags `companion run` and `companion identify` share: connection, configuration, arming, output."""
    add_config_flag(parser)
    parser.add_argument("--connect", metavar="URL", default=DEFAULT_URL,
                        help="udpin:HOST:PORT (listen; default " + DEFAULT_URL + "), udpout:HOST:PORT, "
                             "tcp:HOST:PORT, tcpin:HOST:PORT, or a serial device DEVICE,BAUD "
                             "(/dev/ttyAMA0,921600) or serial:DEVICE:BAUD")
    parser.add_argument("--output", choices=("rates", "motors"),
                        help="rates: SET_ATTITUDE_TARGET body rates + thrust (any PX4); motors: "
                             "HIL_ACTUATOR_CONTROLS (our simulator). Default: the configuration's")
    parser.add_argument("--rate", type=float, metavar="HZ", help="loop rate, Hz (default: the configuration's)")
    parser.add_argument("--clock", choices=("auto", "wall", "vehicle"), default="auto",
                        help="auto: the vehicle clock when the vehicle announces lockstep, else the wall clock")
    parser.add_argument("--timing", choices=("fixed", "sample"), default="fixed",
                        help="wall clock: fixed (default) = one step per period of --rate, phase-locked to the "
                             "samples; sample = one step per ATTITUDE sample as it arrives (dt from the samples' "
                             "times). ATTITUDE's delivery is measured at start-up and said either way")
    parser.add_argument("--log", metavar="FILE", help="flight log CSV (plus FILE.timing.csv, FILE.summary.json)")
    parser.add_argument("--tlog", metavar="FILE", help="raw MAVLink stream in .tlog format")
    parser.add_argument("--arm", action="store_true", help="arm the vehicle (otherwise wait until it is armed)")
    parser.add_argument("--take-over", action="store_true",
                        help="fly a vehicle that is already armed (flown by another companion, a pilot or a "
                             "mission, maybe in the air): the scenario then starts where the vehicle is. "
                             "Without it such a vehicle is refused (exit 1) and no command is sent")
    parser.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (64 hex characters)")
    parser.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default="auto",
                        help="the autopilot's dialect (modes, hold, parameters); auto: from the heartbeat's "
                             "autopilot field. Overrides the file's autopilot.personality")
    parser.add_argument("--set-params", action="store_true",
                        help="ArduPilot: set the parameters the flight needs (GUID_OPTIONS bit 3, "
                             "GUID_TIMEOUT <= 1 s, ATC_ANGLE_BOOST 0 with tilt compensation) instead of refusing")
    parser.add_argument("--hover-thrust", choices=("auto", "param", "measure", "config"), default="auto",
                        help="rates output: where the hover thrust comes from; auto = the vehicle's "
                             "MPC_THR_HOVER (PX4) or MOT_THST_HOVER (ArduPilot), else measured in the hover "
                             "after takeoff")
    parser.add_argument("--heartbeat-timeout", type=float, metavar="S",
                        help="s to wait for the vehicle's heartbeat (default: the configuration's)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a configuration key, e.g. controller.rate_loop_model.gain.roll=14 "
                             "(repeatable; VALUE is YAML)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines, only the summary")


def positive_flag(value: float | None, flag: str) -> None:
    if value is not None and (not math.isfinite(value) or value <= 0):
        raise ConfigError("command line", flag, f"must be a positive number, got {value:g}")


def build_flight(args: argparse.Namespace, printer: Any = None, fly_scenario: bool = True) -> Flight:
    """Load everything `companion run` needs from its flags; raises ConfigError on bad input.

    ``fly_scenario`` False: only the identification, then the landing (`companion identify`).
    """
    identifying = getattr(args, "identify", False) or not fly_scenario
    for flag, path in output_files(args, identifying):   # before the configuration, the link, any file
        check_output_file(path, flag)
    overrides = parse_override_items(args.set)
    labels = {key: "--set" for key in overrides}
    if args.output is not None:
        overrides["controller.output"] = args.output
        labels["controller.output"] = "--output"
    positive_flag(args.rate, "--rate")
    positive_flag(args.duration, "--duration")
    positive_flag(args.heartbeat_timeout, "--heartbeat-timeout")
    if args.rate is not None:
        overrides["controller.loop_rate_hz"] = args.rate
        labels["controller.loop_rate_hz"] = "--rate"
    cfg = load_config(args.config, sections=("vehicle", "controller", "autopilot"), overrides=overrides,
                      override_labels=labels)
    for warning in validate(cfg):  # singular mixer or unstable sampled loop raise ConfigError
        print(f"companion {'run' if fly_scenario else 'identify'}: warning: {warning}", file=sys.stderr)
    c = cfg.controller
    rate = c.loop_rate_hz  # a whole number of ms per period: validate() above refuses any other
    # a command beyond the envelope is refused here, before any socket (it would abort the flight, exit 5)
    scenario = load_scenario(args.scenario, c.envelope, cfg.source_of)
    before = [identify_phase(args, cfg, scenario, fly_scenario)] if identifying else []   # refused before any socket
    key = read_signing_key(args.signing_key) if args.signing_key else None
    settings = RunSettings(
        url=args.connect, output=c.output, rate_hz=rate, clock=args.clock, duration=args.duration,
        arm=args.arm, hover_source=args.hover_thrust, autopilot=args.autopilot, set_params=args.set_params,
        timing=args.timing, take_over=getattr(args, "take_over", False),
        heartbeat_timeout=args.heartbeat_timeout if args.heartbeat_timeout is not None else c.link.heartbeat_timeout,
        link_loss_timeout=c.link.link_loss_timeout, min_sample_rate=c.link.min_sample_rate,
        altitude_source=c.link.altitude_source, quiet=args.quiet,
        snippet_path=getattr(args, "out", None) or (str(snippet_path(args.log)) if args.log else None))
    ids = LinkIds(c.link.system_id, c.link.component_id, c.link.vehicle_system_id, c.link.vehicle_component_id)
    link = MavLink(args.connect, ids, signing_key=key, tlog=args.tlog,
                   command_timeout=c.link.command_timeout, command_retries=c.link.command_retries)
    # refuses true_rates (in process only) before any file is written; the doublets fly without
    # disturbance rejection (the identified model brings the configured one back)
    law = build_runtime_law(doublet_config(cfg) if identifying else cfg)
    try:
        log = FlightLog(args.log, c.output, law.saturation_names)
    except OSError as exc:
        raise ConfigError(str(args.log), "--log", f"cannot write: {exc.strerror or exc}") from None
    return Flight(settings, cfg, scenario, link, log,
                  printer=printer or (lambda line: print(line, file=sys.stderr, flush=True)), law=law,
                  before_scenario=before, fly_scenario=fly_scenario)


def output_files(args: argparse.Namespace, identifying: bool) -> list[tuple[str, Path]]:
    """(flag, path) of every file a flight writes: the log's three, the tlog, the identified model's snippet."""
    files: list[tuple[str, Path]] = []
    if args.log:
        files += [("--log", p) for p in log_paths(args.log)]
    if args.tlog:
        files.append(("--tlog", Path(args.tlog)))
    if identifying:
        out = getattr(args, "out", None)   # companion identify --out; run --identify: beside --log
        if out:
            files.append(("--out", Path(out)))
        elif args.log:
            files.append(("--log", snippet_path(args.log)))
    return files


def identify_phase(args: argparse.Namespace, cfg: Config, scenario: Scenario,
                   fly_scenario: bool = True) -> IdentifyPhase:
    """The identification phase `--identify` (and `companion identify`) flies; ConfigError when it cannot.

    It identifies an autopilot's rate loop through the HGO law's rate setpoints: the rates output and
    the ``hgo`` law only.
    """
    what = "--identify" if getattr(args, "identify", False) else "companion identify"
    if cfg.controller.output != "rates":
        raise ConfigError(cfg.source_of("controller.output"), "controller.output",
                          f"{what} identifies the autopilot's rate loop through the rates output, not "
                          f"{cfg.controller.output} (the motors output has no rate loop to identify); "
                          "use --output rates")
    if cfg.controller.law != "hgo":
        raise ConfigError(cfg.source_of("controller.law"), "controller.law",
                          f"{what} flies its doublets through the hgo law's rate output, not {cfg.controller.law}")
    altitude = getattr(args, "identify_altitude", None)
    positive_flag(altitude, "--identify-altitude" if getattr(args, "identify", False) else "--altitude")
    if altitude is None:
        takeoff = -scenario.command_at(0.0, 0.0, 0.0)[3]   # m up at the scenario's start
        altitude = takeoff if takeoff >= MIN_IDENTIFY_ALTITUDE else DEFAULT_IDENTIFY_ALTITUDE
    # the controller flown on settles in the hover before a scenario; nothing to settle for a landing
    return IdentifyPhase(cfg, altitude, settle=SWAP_SETTLE if fly_scenario else 0.0)


def identification_lines(ident: dict[str, Any] | None) -> list[str]:
    """The identified rate-loop model for the summary printed at exit (none without an identification)."""
    if not ident:
        return []
    if ident.get("error"):
        return [f"identification failed ({ident['error']}): the configured rate-loop model was flown"]
    # the model flown per axis (identified, or the configured one where refused), then the fit's judgement
    lines = [f"{'axis':8s} {'form':13s} {'k|wn':>7s} {'zeta':>5s} {'tau ms':>7s} {'held-out':>9s} {'noise':>9s}"
             "  rate-loop model"]
    for axis, f in ident["axes"].items():
        m = ident["model"][axis]
        first = m["form"] == "first_order"
        lag = m["gain"] if first else m["natural_frequency"]
        zeta = "-" if first else f"{m['damping']:.2f}"
        held, noise = f.get("heldout"), f.get("noise")
        used = "identified" if f["accepted"] else f"configured (fit refused: {f['reason']})"
        lines.append(f"{axis:8s} {m['form']:13s} {lag:7.3g} {zeta:>5s} {m['delay'] * 1e3:7.1f} "
                     f"{'-' if held is None else f'{held:.2e}':>9s} {'-' if noise is None else f'{noise:.2e}':>9s}"
                     f"  {used}")
    if ident.get("snippet_file"):
        lines.append(f"controller.rate_loop_model snippet: {ident['snippet_file']}")
    return lines


def format_summary(result: FlightResult) -> str:
    """The short table printed at exit."""
    s = result.summary
    lines = [f"exit {result.code}: {result.reason}"]
    # one unit per quantity, as the demo's table: angles in deg, z in m (the summary keeps rad)
    lines += deviation_lines(s.get("channels", {}))
    lines += identification_lines(s.get("identification"))
    loop = s.get("loop", {})
    if loop and loop.get("steps"):   # nothing to say of a loop that never ran (a start-up failure)
        comp = loop.get("compute", {})
        jit = loop.get("period_jitter", {})
        text = (f"loop: {loop.get('steps')} steps on the {loop.get('clock')} clock, overruns "
                f"{loop.get('overruns')}, missing/late attitude {loop.get('missing_attitude')}/"
                f"{loop.get('late_attitude')}, step median {comp.get('median_us', math.nan):.0f} us")
        if math.isfinite(jit.get("median_us", math.nan)):  # wall clock only
            text += (f", jitter median/p99/max {jit['median_us']:.0f}/{jit['p99_us']:.0f}/"
                     f"{jit['max_us']:.0f} us, {loop.get('achieved_rate_hz', math.nan):.1f} Hz")
        lines.append(text)
    sat = s.get("saturation_counts")
    if sat:
        lines.append("saturated steps: " + ", ".join(f"{k} {v}" for k, v in sat.items()))
    link = s.get("link")
    if link:
        lines.append("link: " + ", ".join(f"{k} {v}" for k, v in link.items()))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Entry point of `companion run`; returns the exit status (DESIGN §3a)."""
    flight = build_flight(args)
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, flight.request_stop)
    if hasattr(signal, "SIGXFSZ"):
        # a file-size limit then shows as EFBIG on the write, which the logs survive (exit 6)
        previous[signal.SIGXFSZ] = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        result = flight.run()
        # the flight is over and handed back: a stop request now must not cut the summary short
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        print_summary(flight, result)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return result.code


def print_summary(flight: Flight, result: FlightResult) -> None:
    """The summary table on stdout, for a run whose loop ran; a start-up failure is its one exit line
    (on stderr, printed by the flight), not twice."""
    if flight.session.loop_started:
        print(format_summary(result), flush=True)
