"""Flying the campaign's flights: one flight's row, a batch as a Dask task, the campaign on a cluster.

A task is a batch of flight ids; it returns the batch's rows (drawn values, metrics, outcome and
success), and the client writes them as one part file as each task finishes. The tasks carry the
spec, the companion's configuration and the scenario as values, so workers need the ``companion``
package (``pip install 'hgo-companion[campaign]'``) and no files. Dask is imported only here and
only when the campaign runs.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from companion.config import Config
from companion.evaluation.campaign_spec import CampaignSpec, apply, draw
from companion.evaluation.campaign_store import batches, finished_batches, write_part
from companion.evaluation.compare import summarize
from companion.evaluation.driver import fly
from companion.evaluation.flight_metrics import flight_metrics, success
from companion.scenario import Scenario


def fly_flight(spec: CampaignSpec, base: Config, scenario: Scenario, flight_id: int) -> dict[str, Any]:
    """Draw, fly and measure flight ``flight_id``; its Parquet row (no wall-clock values in it)."""
    draws = draw(spec, flight_id)
    sim, model = apply(draws, base, spec)
    record = fly(sim, model, scenario, int(draws["sim_seed"]), keep_truth=False)
    m = flight_metrics(record, model.controller)
    summarize(m, record.estimates)
    limits = spec.success_limits()
    ok = success(m, limits) and m["max_tilt"] < limits["max_tilt"]
    row: dict[str, Any] = {"flight_id": int(flight_id), "sim_seed": int(draws["sim_seed"]),
                           "outcome": record.outcome, "success": bool(ok)}
    for k, v in draws.items():
        if k != "sim_seed":
            row[k] = float(v)
    for k, v in m.items():
        if isinstance(v, bool):
            row[k] = v
        elif isinstance(v, int):
            row[k] = int(v)
        else:
            row[k] = float(v)
    return row


def fly_batch(spec: CampaignSpec, base: Config, scenario: Scenario, ids: Sequence[int]) -> list[dict[str, Any]]:
    """A Dask task: the rows of the flights ``ids``, in order."""
    return [fly_flight(spec, base, scenario, i) for i in ids]


class Progress:
    """A one-line progress bar on stderr: flights done, rate, time left."""

    def __init__(self, total: int, already: int, stream: Any = sys.stderr, width: int = 30) -> None:
        self.total = total
        self.already = already
        self.done = already
        self.start = time.monotonic()
        self.stream = stream
        self.width = width
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last_line = 0.0

    def update(self, n: int) -> None:
        self.done += n
        elapsed = time.monotonic() - self.start
        flown = self.done - self.already
        rate = flown / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.nan
        filled = int(self.width * self.done / max(self.total, 1))
        bar = "#" * filled + "." * (self.width - filled)
        eta = f"{left / 60:.1f} min left" if math.isfinite(left) else ""
        line = f"campaign [{bar}] {self.done}/{self.total} flights, {rate * 60:.1f} flights/min, {eta}"
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + line.ljust(100))
        elif now - self._last_line >= 10.0 or self.done == self.total:
            self.stream.write(line + "\n")  # a log file: a line every 10 s, not a carriage-return stream
            self._last_line = now
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def open_client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """(client, cluster): a LocalCluster of ``workers`` single-threaded processes, or the scheduler at
    ``scheduler`` (cluster None then)."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        from companion.config import ConfigError
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError("--scheduler", scheduler, f"cannot connect to a Dask scheduler there: {exc}") from None
    import os
    n = workers or max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=40)
    return Client(cluster), cluster


def run_batches(client: Any, spec: CampaignSpec, base: Config, scenario: Scenario, flights: int, out: Path,
                on_done: Callable[[int], None] | None = None) -> int:
    """Fly every batch of the first ``flights`` flights that has no part file yet; returns how many batches
    were flown. Each finished batch is written at once (part files in completion order)."""
    from dask.distributed import as_completed

    todo = [(k, ids) for k, ids in enumerate(batches(flights, spec.batch_size)) if k not in finished_batches(out)]
    if not todo:
        return 0
    spec_f, base_f, scen_f = client.scatter([spec, base, scenario], broadcast=True)
    futures = {}
    for k, ids in todo:
        fut = client.submit(fly_batch, spec_f, base_f, scen_f, ids, key=f"campaign-{spec.digest}-batch-{k}",
                            pure=False)
        futures[fut] = k
    for fut in as_completed(futures):
        k = futures[fut]
        rows = fut.result()
        write_part(out, k, rows)
        if on_done is not None:
            on_done(len(rows))
    return len(todo)
