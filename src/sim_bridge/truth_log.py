"""Truth log: CSV, one row per control period, the true state when that tick's samples were taken.

Columns are :data:`sim_bridge.simulator.TRUTH_COLUMNS` (DESIGN §3a): ``t`` simulation time (s, the
clock of time_boot_ms / 1000), position and velocity NED (m, m/s), Euler angles ZYX (rad), body rates
``p, q, r`` and Euler-angle rates (rad/s), rotor speeds (rad/s), ``armed`` (0/1) and the PX4 ``mode``
name. Floats are written with ``repr`` so that two identical runs give byte-identical files.

Rows are buffered and flushed to the OS every :attr:`TruthLog.flush_every` rows and on
:meth:`TruthLog.close`, so a log is complete however the process ends through Python (the CLI turns
SIGINT/SIGTERM into a normal stop that closes it).
"""

from __future__ import annotations

import operator
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

from sim_bridge.simulator import TRUTH_COLUMNS

_COLUMNS_OF = operator.itemgetter(*TRUTH_COLUMNS)


class TruthLog:
    """CSV writer of truth rows.

    Parameters
    ----------
    path : str or Path
        File to write (truncated).
    flush_every : int
        Rows between flushes to the OS.

    Raises
    ------
    OSError
        If the file cannot be opened.
    """

    def __init__(self, path: str | Path, flush_every: int = 250) -> None:
        self.path = Path(path)
        self._file: TextIO | None = open(self.path, "w", encoding="utf-8", newline="")
        self._file.write(",".join(TRUTH_COLUMNS) + "\n")
        self.flush_every = flush_every
        self.rows = 0

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one row (a mapping with every column of TRUTH_COLUMNS)."""
        f = self._file
        if f is None:
            return
        # Floats (all but a few columns) formatted inline; the rest as _fmt does.
        f.write(",".join([repr(v) if v.__class__ is float else _fmt(v) for v in _COLUMNS_OF(row)]) + "\n")
        self.rows += 1
        if self.rows % self.flush_every == 0:
            f.flush()

    def close(self) -> None:
        """Flush and close; further writes are ignored."""
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)
