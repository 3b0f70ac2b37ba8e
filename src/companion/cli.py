"""`companion` command line: one entry point, one module per subcommand.

Each subcommand module exposes ``configure_parser(parser)`` and ``run(args) -> int`` (the exit status).
Configuration errors (:class:`companion.config.ConfigError`) become one line on stderr and status 2.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from collections.abc import Sequence

from companion import __version__
from companion.config import ConfigError
from companion.config.command_line import Parser, parse_with_subcommand_usage

# subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "design": ("companion.design_report", "print the controller and observer design for a configuration"),
    "run": ("companion.runtime.run_command", "fly the vehicle over MAVLink with the HGO controller"),
    "identify": ("companion.runtime.identify_command",
                 "take off, identify the autopilot's rate loop per axis (first or second order, with its delay) in "
                 "the hover, land; "
                 "print the model and write it as a controller.rate_loop_model snippet"),
    "preflight": ("companion.runtime.preflight_command",
                  "check everything short of arming on the bench: link, vehicle, streams, parameters, timing, "
                  "step cost (read only)"),
    "demo": ("companion.runtime.demo_command",
             "launch the simulator and fly a scenario (the bundled one by default) in lockstep, "
             "with metrics and plots"),
    "compare": ("companion.evaluation.compare_command",
                "fly every control law under every condition of DESIGN §6 in process and tabulate them"),
    "campaign": ("companion.evaluation.campaign_command",
                 "Monte Carlo robustness campaign of seeded in-process flights on Dask, with a report"),
    "plot": ("companion.evaluation.plot_command", "the demo's figures from any flight log (and its truth log)"),
    "config": ("companion.config_command",
               "list the bundled files (configurations, autopilot profiles, scenario, campaign spec) that "
               "--config, --autopilot, --scenario and --spec take by name; print where one is, or copy it to edit"),
}

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # DESIGN §3a; Ctrl-C outside a flight (a flight handles its own signals)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered (no prefix matching anywhere)."""
    parser = Parser(
        prog="companion",
        description="HGO attitude companion: the paper's high-gain observer and reference-model "
                    "controller, flying a quadrotor over MAVLink.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and module_name.startswith(exc.name):
                continue  # subcommand not built yet in this checkout
            raise
        p = sub.add_parser(name, help=help_text, description=help_text[0].upper() + help_text[1:] + ".")
        module.configure_parser(p)
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``companion`` console script; returns the exit status."""
    command: str | None = None  # known once the arguments are parsed
    try:
        parser = build_parser()
        args = parse_with_subcommand_usage(parser, argv)
        command = args.command
        if getattr(args, "_run", None) is None:
            parser.print_help(sys.stderr)
            return EXIT_USAGE
        return int(args._run(args))
    except ConfigError as exc:
        print(f"companion {command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"companion{f' {command}' if command else ''}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def console_main() -> None:
    """The ``companion`` console script: :func:`main`, then exit with its status.

    Once the status is known a late SIGINT/SIGTERM (a second Ctrl-C, a supervisor's stop arriving as
    the flight ends) no longer counts: the hand-back is done and the logs are closed, so the process
    ends with the status it has instead of a KeyboardInterrupt in the interpreter's shutdown (killed
    by the signal, status −2).
    """
    code = main()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    sys.exit(code)


if __name__ == "__main__":
    console_main()
