"""Flight scenarios: a YAML list of command segments, and the pure command function ``command_at(t)``.

A scenario file is a mapping (DESIGN §3a)::

    duration: 44.0            # s from the start of the scenario (arming), then the companion lands
    segments:
      - {at: 0.0, channel: altitude, kind: step, to: 2.0}      # metres up from the takeoff point
      - {at: 8.0, channel: roll, kind: step, to: 10.0}         # degrees
      - {at: 32.0, channel: yaw, kind: ramp, to: 10.0, over: 2.0}

People write degrees and metres up; everything this module returns is SI in the controller's
convention: roll, pitch, yaw in rad (yaw relative to the heading at takeoff, continuous), and
altitude in metres up relative to the takeoff point. :meth:`Scenario.command_at` turns that into
the controller command ``[roll, pitch, yaw, z]`` with z NED (down).

Every channel starts at 0 (level, takeoff heading, takeoff altitude). A ramp runs from the value the
channel has at its ``at`` to ``to`` over ``over`` seconds. Segments of one channel must not overlap,
and every segment starts before ``duration`` (a later one would never be flown; a ramp may run past
it and is then cut short by the landing).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from companion.config import ConfigError, Envelope, read_yaml_document, resolve_input_file

CHANNELS: tuple[str, ...] = ("roll", "pitch", "yaw", "altitude")
KINDS: tuple[str, ...] = ("step", "ramp")
DEFAULT_SCENARIO = "default_scenario.yaml"


@dataclass(frozen=True)
class Segment:
    """One command change of one channel.

    Attributes
    ----------
    at : float
        Start time, s from the start of the scenario.
    channel : str
        ``roll``, ``pitch``, ``yaw`` or ``altitude``.
    kind : str
        ``step`` or ``ramp``.
    to : float
        Target in SI: rad for angles (yaw relative to the takeoff heading), m up for altitude.
    over : float
        Ramp duration in s (0 for steps).
    """

    at: float
    channel: str
    kind: str
    to: float
    over: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: segments sorted by start time and a duration in s."""

    segments: tuple[Segment, ...]
    duration: float
    source: str = "<memory>"

    def channel_value(self, channel: str, t: float) -> float:
        """Value of one channel at scenario time ``t`` (s), SI (rad, or m up)."""
        value = 0.0
        for seg in self.segments:
            if seg.channel != channel or t < seg.at:
                continue
            if seg.kind == "step" or seg.over <= 0.0 or t >= seg.at + seg.over:
                value = seg.to
            else:
                start = value
                value = start + (seg.to - start) * (t - seg.at) / seg.over
        return value

    def relative_command(self, t: float) -> tuple[float, float, float, float]:
        """(roll rad, pitch rad, yaw rad relative to takeoff, altitude m up relative to takeoff)."""
        # A steps-only scenario is constant between segment starts: its values per interval, looked up
        # (hot path: the runtime asks several times a step)
        table = self.__dict__.get("_steps")
        if table is None:
            table = self._step_table()
            object.__setattr__(self, "_steps", table)
        if table and t == t:
            starts, values = table
            return values[bisect_right(starts, t)]
        return tuple(self.channel_value(ch, t) for ch in CHANNELS)  # type: ignore[return-value]

    def _step_table(self) -> tuple[tuple[float, ...], tuple[tuple[float, float, float, float], ...]] | tuple[()]:
        """Steps only: the segment starts, sorted, and the command before the first and from each on
        (``channel_value`` at it); () when the scenario has a ramp."""
        if not all(seg.kind == "step" for seg in self.segments):
            return ()
        starts = self.change_times()
        before = tuple(self.channel_value(ch, -math.inf) for ch in CHANNELS)
        return starts, (before, *(tuple(self.channel_value(ch, a) for ch in CHANNELS) for a in starts))

    def command_at(self, t: float, yaw0: float = 0.0, z0: float = 0.0) -> tuple[float, float, float, float]:
        """Controller command at scenario time ``t``.

        Parameters
        ----------
        t : float
            Seconds since the start of the scenario (before 0 the initial command holds).
        yaw0 : float
            Heading at takeoff, rad (continuous).
        z0 : float
            z (NED, down, m) of the takeoff point.

        Returns
        -------
        tuple of 4 floats
            ``(roll, pitch, yaw, z)``: rad, rad, rad continuous, m NED (down).
        """
        roll, pitch, yaw, alt = self.relative_command(t)
        return (roll, pitch, yaw0 + yaw, z0 - alt)

    def change_times(self) -> tuple[float, ...]:
        """Start times of the segments, s, sorted and unique."""
        return tuple(sorted({seg.at for seg in self.segments}))


def _number(raw: Any, source: str, key: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(float(raw)):
        raise ConfigError(source, key, f"must be a finite number, got {raw!r}")
    return float(raw)


def parse_scenario(data: Any, source: str = "<memory>", envelope: Envelope | None = None,
                   envelope_source: str | Callable[[str], str] = "configuration") -> Scenario:
    """Validate the parsed YAML of a scenario.

    Parameters
    ----------
    data : Any
        The mapping read from the file (``duration`` and ``segments``).
    source : str
        Name of the file, for error messages.
    envelope : Envelope, optional
        When given, every command the scenario gives must lie within it (:func:`check_envelope`).
    envelope_source : str or callable
        Where the envelope came from (a configuration file, ``--set``), for error messages
        (see :func:`check_envelope`).

    Raises
    ------
    ConfigError
        Naming the file and the offending key (``segments[3].to``).
    """
    if not isinstance(data, dict):
        raise ConfigError(source, "file", "must be a mapping with duration and segments")
    for key in data:
        if key not in ("duration", "segments"):
            raise ConfigError(source, str(key), "unknown key (expected duration, segments)")
    if "duration" not in data:
        raise ConfigError(source, "duration", "missing key")
    duration = _number(data["duration"], source, "duration")
    if duration <= 0:
        raise ConfigError(source, "duration", f"must be positive, got {duration:g}")
    raw_segments = data.get("segments", [])
    if not isinstance(raw_segments, list):
        raise ConfigError(source, "segments", "must be a list")
    segments: list[Segment] = []
    for i, raw in enumerate(raw_segments):
        key = f"segments[{i}]"
        if not isinstance(raw, dict):
            raise ConfigError(source, key, "must be a mapping {at, channel, kind, to, over}")
        for name in raw:
            if name not in ("at", "channel", "kind", "to", "over"):
                raise ConfigError(source, f"{key}.{name}", "unknown key (expected at, channel, kind, to, over)")
        for name in ("at", "channel", "kind", "to"):
            if name not in raw:
                raise ConfigError(source, f"{key}.{name}", "missing key")
        at = _number(raw["at"], source, f"{key}.at")
        if at < 0:
            raise ConfigError(source, f"{key}.at", f"must be at least 0, got {at:g}")
        if at >= duration:
            # refused rather than warned: a file that says one thing and flies another is a mistake,
            # and the file is checked before anything flies (`--duration` may still cut a scenario short)
            raise ConfigError(source, f"{key}.at", f"{at:g} s is not before the end of the scenario "
                              f"(duration {duration:g} s): it would never be flown")
        channel = raw["channel"]
        if channel not in CHANNELS:
            raise ConfigError(source, f"{key}.channel", f"must be one of {', '.join(CHANNELS)}, got {channel!r}")
        kind = raw["kind"]
        if kind not in KINDS:
            raise ConfigError(source, f"{key}.kind", f"must be step or ramp, got {kind!r}")
        to = _number(raw["to"], source, f"{key}.to")
        over = 0.0
        if kind == "ramp":
            if "over" not in raw:
                raise ConfigError(source, f"{key}.over", "missing key (ramps need a duration)")
            over = _number(raw["over"], source, f"{key}.over")
            if over <= 0:
                raise ConfigError(source, f"{key}.over", f"must be positive, got {over:g}")
        elif "over" in raw:
            raise ConfigError(source, f"{key}.over", "only ramps take a duration")
        if channel == "altitude":
            if to < 0:
                raise ConfigError(source, f"{key}.to", f"altitude must be at least 0 m up, got {to:g}")
        else:
            to = math.radians(to)
        segments.append(Segment(at=at, channel=channel, kind=kind, to=to, over=over))
    ordered = sorted(enumerate(segments), key=lambda item: (item[1].at, item[0]))
    last_end: dict[str, float] = {}
    for index, seg in ordered:
        end = last_end.get(seg.channel)
        if end is not None and seg.at < end:
            raise ConfigError(source, f"segments[{index}].at",
                              f"overlaps the previous {seg.channel} ramp (ends at {end:g} s)")
        last_end[seg.channel] = seg.at + seg.over
    scenario = Scenario(segments=tuple(seg for _, seg in ordered), duration=duration, source=source)
    if envelope is not None:
        check_envelope(scenario, envelope, envelope_source, [index for index, _ in ordered])
    return scenario


def check_envelope(scenario: Scenario, envelope: Envelope,
                   envelope_source: str | Callable[[str], str] = "configuration",
                   indices: list[int] | None = None) -> None:
    """Refuse a scenario whose commands leave the companion's envelope (a flight would abort, exit 5).

    Roll and pitch targets against ``max_cmd_tilt`` (rad, each angle on its own, as the runtime's
    check), altitude targets against ``max_altitude`` (m up from the takeoff point), and the angle
    ramps' rates (rad/s, from the value the channel has at the ramp's start) against ``max_cmd_rate``.

    Parameters
    ----------
    scenario : Scenario
    envelope : Envelope
        ``controller.envelope``.
    envelope_source : str or callable
        Where the envelope came from, for the message: a name, or a function of the dotted key
        (:meth:`companion.config.Config.source_of`, so that a ``--set`` is named as such).
    indices : list of int, optional
        The file's index of each of ``scenario.segments`` (they are sorted by time), for the key named.

    Raises
    ------
    ConfigError
        Naming the scenario file, the segment (``segments[2].to``) and the limit with its value.
    """
    def limit(name: str) -> str:
        dotted = f"controller.envelope.{name}"
        origin = envelope_source(dotted) if callable(envelope_source) else envelope_source
        return f"{origin}: {dotted}"

    for n, seg in enumerate(scenario.segments):
        key = f"segments[{indices[n] if indices is not None else n}]"
        if seg.channel in ("roll", "pitch") and abs(seg.to) > envelope.max_cmd_tilt + 1e-9:
            raise ConfigError(scenario.source, f"{key}.to",
                              f"{seg.channel} {math.degrees(seg.to):g} deg is beyond the envelope's "
                              f"max_cmd_tilt, {math.degrees(envelope.max_cmd_tilt):.1f} deg ({limit('max_cmd_tilt')})")
        if seg.channel == "altitude" and seg.to > envelope.max_altitude + 1e-9:
            raise ConfigError(scenario.source, f"{key}.to",
                              f"altitude {seg.to:g} m up is beyond the envelope's max_altitude, "
                              f"{envelope.max_altitude:g} m ({limit('max_altitude')})")
        if seg.kind == "ramp" and seg.channel != "altitude":
            start = scenario.channel_value(seg.channel, seg.at - 1e-9) if seg.at > 0.0 else 0.0
            rate = abs(seg.to - start) / seg.over
            if rate > envelope.max_cmd_rate + 1e-9:
                raise ConfigError(scenario.source, f"{key}.over",
                                  f"the {seg.channel} ramp turns at {math.degrees(rate):g} deg/s, beyond the "
                                  f"envelope's max_cmd_rate, {math.degrees(envelope.max_cmd_rate):.0f} deg/s "
                                  f"({limit('max_cmd_rate')})")


def default_scenario_path() -> Path:
    """Path of the bundled scenario (takeoff to 2 m, 10° roll, pitch and yaw doublets, land)."""
    return Path(str(resources.files("companion") / "data" / DEFAULT_SCENARIO))


def load_scenario(path: str | Path | None = None, envelope: Envelope | None = None,
                  envelope_source: str | Callable[[str], str] = "configuration") -> Scenario:
    """Read and validate a scenario file; None reads the bundled default.

    With ``envelope`` (``controller.envelope``), a command beyond it is refused (:func:`check_envelope`);
    ``envelope_source`` names where the envelope came from.

    Raises
    ------
    ConfigError
        Unreadable file, invalid YAML or an invalid entry, naming the file and key.
    """
    p = resolve_input_file(path, "scenario") if path is not None else default_scenario_path()
    label = str(p)
    data = read_yaml_document(p, label)
    return parse_scenario(data, label, envelope, envelope_source)
