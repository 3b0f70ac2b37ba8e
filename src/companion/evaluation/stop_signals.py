"""SIGTERM stops a comparison or a campaign as Ctrl-C does: a service manager's or a job scheduler's stop.

Both commands write what finished and exit 130 on KeyboardInterrupt; :func:`sigterm_as_interrupt` makes
SIGTERM raise it too for the length of the command, and puts the previous handler back afterwards, so
that a caller running the command in its own process (``companion.cli.main``) keeps its own.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from typing import Any

__all__ = ["sigterm_as_interrupt"]


def _interrupt(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises KeyboardInterrupt (in the main thread, where handlers run)."""
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
