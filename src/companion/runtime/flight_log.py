"""Files of a flight (DESIGN §3a): FLIGHT.csv, FLIGHT.timing.csv, FLIGHT.summary.json.

The flight log holds only vehicle-clock data, so two lockstep runs compare equal byte for byte; wall
timing (compute time, wake-up lateness) goes to the timing file beside it. Values are written with
``repr`` (shortest round-trip form). Flight-log rows are flushed as they are written, so a log cut
short by a crash is still parseable up to the last step answered; the timing file is buffered.

A file that cannot be written (disk full, a file-size limit: EFBIG with SIGXFSZ ignored) never stops
the flight: the first error is kept (and said once through ``on_error``), that file is closed, and the
summary says where the log ends (exit 6 where the flight would otherwise end 0, DESIGN §3a).
"""

from __future__ import annotations

import csv
import gzip
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

# t and phase, then numbers, then 0/1 flags (the row writer formats the three groups separately)
STATE_COLUMNS = ("t", "phase", "cmd_roll", "cmd_pitch", "cmd_yaw", "cmd_z",
                 "meas_roll", "meas_pitch", "meas_yaw", "meas_z",
                 "est_roll", "est_roll_rate", "est_pitch", "est_pitch_rate", "est_yaw", "est_yaw_rate",
                 "est_z", "est_z_rate", "ref_roll", "ref_pitch", "ref_yaw", "ref_z",
                 "u1", "u2", "u3", "u4", "heading_shift")
OUTPUT_COLUMNS = {"motors": ("motor1", "motor2", "motor3", "motor4"),
                  "rates": ("rate_p", "rate_q", "rate_r", "thrust")}
FLAG_HEAD_COLUMNS = ("att_fresh", "z_fresh")
TAIL_COLUMNS = ("sent", "landed")
TIMING_COLUMNS = ("t", "step", "wake_late_us", "period_us", "compute_us", "periods", "att_age_ms", "z_age_ms")


def log_paths(log: str | Path) -> tuple[Path, Path, Path]:
    """(FLIGHT.csv, FLIGHT.timing.csv, FLIGHT.summary.json) for ``--log FLIGHT.csv``."""
    p = Path(log)
    stem = p.with_suffix("") if p.suffix.lower() == ".csv" else p
    return (p, stem.with_name(stem.name + ".timing.csv"), stem.with_name(stem.name + ".summary.json"))


def snippet_path(log: str | Path) -> Path:
    """FLIGHT.rate_loop_model.yaml beside ``--log FLIGHT.csv``: the identified model as a configuration snippet."""
    p = Path(log)
    stem = p.with_suffix("") if p.suffix.lower() == ".csv" else p
    return stem.with_name(stem.name + ".rate_loop_model.yaml")


def flight_columns(output: str, saturation_names: Sequence[str]) -> tuple[str, ...]:
    """Header of the flight log for an output (``motors`` or ``rates``) and the core's saturation names."""
    return (STATE_COLUMNS + OUTPUT_COLUMNS[output] + FLAG_HEAD_COLUMNS + tuple(saturation_names)
            + TAIL_COLUMNS)


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace('"', '""') + '"' if ("," in v or '"' in v) else v
    if isinstance(v, bool) or type(v).__name__ == "bool_":
        return "1" if v else "0"
    if v is None:
        return "nan"
    if isinstance(v, int):
        return str(v)
    f = float(v)
    return repr(f) if math.isfinite(f) else "nan"


class CsvWriter:
    """A CSV file with a header row, one row per call, flushed at once.

    A write that fails (OSError: ENOSPC, EFBIG, ...) closes the file and is reported once through
    ``on_error(path, error)``; later rows are dropped.
    """

    def __init__(self, path: Path, columns: Sequence[str], flush_every_row: bool = True,
                 on_error: Callable[[Path, OSError], None] | None = None) -> None:
        self.path = path
        self.flush_every_row = flush_every_row
        self.columns = tuple(columns)
        self.on_error = on_error
        self.error: OSError | None = None
        self.rows = 0
        self._file: TextIO | None = open(path, "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._file, lineterminator="\n")
        self._writer.writerow(self.columns)
        self._file.flush()

    def fail(self, exc: OSError) -> None:
        """Stop writing after ``exc``: close what can be closed, say it once."""
        if self.error is not None:
            return
        self.error = exc
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass
        if self.on_error is not None:
            self.on_error(self.path, exc)

    def write_line(self, line: str) -> None:
        """One preformatted line (with its newline)."""
        f = self._file
        if f is None:
            return
        try:
            f.write(line)
            if self.flush_every_row:
                f.flush()
        except OSError as exc:
            self.fail(exc)
            return
        self.rows += 1

    def write(self, values: Sequence[Any]) -> None:
        if self._file is None:
            return
        isfinite = math.isfinite
        self.write_line(",".join([repr(v) if type(v) is float and isfinite(v) else _fmt(v) for v in values]) + "\n")

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self._file = None
                self.fail(exc)
            self._file = None


class FlightLog:
    """Flight CSV + timing CSV + summary JSON of one run (any of them may be disabled with None)."""

    def __init__(self, log: str | Path | None, output: str, saturation_names: Sequence[str]) -> None:
        self.columns = flight_columns(output, saturation_names)
        self.flight: CsvWriter | None = None
        self.timing: CsvWriter | None = None
        self.summary_path: Path | None = None
        self.on_error: Callable[[str], None] | None = None   # one line for people, once per file
        self.errors: list[str] = []
        self.last_t: float | None = None    # t of the last flight-log row written
        if log is not None:
            flight, timing, summary = log_paths(log)
            self.flight = CsvWriter(flight, self.columns, on_error=self._failed)
            # the timing file is diagnostics: buffered (a crash may cut its tail), the flight log is not
            self.timing = CsvWriter(timing, TIMING_COLUMNS, flush_every_row=False, on_error=self._failed)
            self.summary_path = summary

    def _failed(self, path: Path, exc: OSError) -> None:
        where = "" if path != getattr(self.flight, "path", None) or self.last_t is None \
            else f" after the row at t={self.last_t!r} s"
        text = f"cannot write {path}: {exc.strerror or exc}; the file ends there{where} (flying on)"
        self.errors.append(text)
        if self.on_error is not None:
            self.on_error(text)

    def report_error(self, text: str) -> None:
        """Another file of the flight (the tlog) could not be written."""
        self.errors.append(text)
        if self.on_error is not None:
            self.on_error(text)

    @property
    def complete(self) -> bool:
        return not self.errors

    def status(self) -> dict[str, Any]:
        """For the summary: whether the logs are complete, the errors, where the flight log ends."""
        return {"complete": self.complete, "errors": list(self.errors),
                "flight_rows": self.flight.rows if self.flight is not None else 0, "last_t": self.last_t}

    def row(self, values: Sequence[Any]) -> None:
        """One flight-log row of any values (formatted one by one)."""
        if self.flight is not None:
            self.flight.write(values)

    def row_fast(self, t: float, phase: str, numbers: Sequence[float], flags: Sequence[Any]) -> None:
        """One flight-log row from its parts: t, phase, the numeric columns, then the 0/1 flags.

        The hot path of the control loop: ``repr`` of plain floats (nan and inf as Python writes them).
        """
        w = self.flight
        if w is None or w._file is None:
            return
        w.write_line(f"{t!r},{phase},{','.join(map(repr, numbers))},"
                     f"{','.join(['1' if f else '0' for f in flags])}\n")
        if w.error is None:
            self.last_t = t

    def timing_row(self, values: Sequence[Any]) -> None:
        if self.timing is not None:
            self.timing.write(values)

    def write_summary(self, summary: dict[str, Any]) -> None:
        """The summary as strict JSON (a figure that does not exist, e.g. jitter on the vehicle clock, is null)."""
        if self.summary_path is not None:
            try:
                self.summary_path.write_text(json.dumps(strict_json(summary), indent=2, sort_keys=True,
                                                        default=_json_default, allow_nan=False) + "\n",
                                             encoding="utf-8")
            except OSError as exc:
                self.report_error(f"cannot write {self.summary_path}: {exc.strerror or exc}")

    def close(self) -> None:
        for w in (self.flight, self.timing):
            if w is not None:
                w.close()


def strict_json(o: Any) -> Any:
    """A copy of ``o`` with NaN and infinities replaced by None (JSON has no such numbers)."""
    if isinstance(o, dict):
        return {k: strict_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [strict_json(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)


def read_csv(path: str | Path) -> dict[str, list[Any]]:
    """Read one of our CSV files into columns: numbers as floats, other cells as strings (``.gz``: gzip'd)."""
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rt", newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        cols: dict[str, list[Any]] = {h: [] for h in header}
        for row in reader:
            if len(row) != len(header):
                continue  # a line cut short by a crash
            for h, cell in zip(header, row, strict=True):
                try:
                    cols[h].append(float(cell))
                except ValueError:
                    cols[h].append(cell)
    return cols
