"""The campaign's results on disk: a Parquet dataset of part files and a manifest (DESIGN §6).

``OUT/flights/part-NNNNN.parquet`` holds batch NNNNN: the rows of B flights (the batch size) as they
finished, in any order of flight ids, or fewer for the last batch and for the flights that had finished
when the campaign was interrupted. Each is written to a temporary name and renamed once complete, so a
killed campaign leaves only whole part files, and ``--resume`` flies exactly the flights that are in
none (:func:`finished_flights`). ``OUT/campaign.json``
records what decides the flights (the spec's digest and text, the configuration, the number of
flights) so that a resume continues the same campaign and a replay draws the same flight.
pyarrow is imported only here (the ``campaign`` extra).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PART_DIR = "flights"
MANIFEST = "campaign.json"
_PART = re.compile(r"^part-(\d{5,})\.parquet$")
MAX_BATCH = 25   # flights per part file at most, by default


def part_path(out: Path, batch: int) -> Path:
    """Where batch ``batch`` is written."""
    return out / PART_DIR / f"part-{batch:05d}.parquet"


def default_batch_size(flights: int, workers: int) -> int:
    """Flights per part file by default: about four part files per worker, at most :data:`MAX_BATCH`.

    A part file is written when a batch's flights have finished (flights are tasks of their own, so the
    batch size decides neither which worker flies what nor how often the progress moves): small enough
    that a killed campaign loses little, large enough that 1000 flights are not 1000 files.
    """
    return max(1, min(MAX_BATCH, math.ceil(flights / (4 * max(workers, 1)))))


def finished_batches(out: Path) -> set[int]:
    """Numbers of the complete part files (temporary files of a killed run are not counted)."""
    folder = out / PART_DIR
    if not folder.is_dir():
        return set()
    done = set()
    for p in folder.iterdir():
        m = _PART.match(p.name)
        if m:
            done.add(int(m.group(1)))
    return done


def finished_flights(out: Path) -> set[int]:
    """Flight ids that have a row in a complete part file."""
    import pyarrow.parquet as pq

    ids: set[int] = set()
    for batch in finished_batches(out):
        ids.update(int(i) for i in pq.read_table(part_path(out, batch), columns=["flight_id"])["flight_id"].to_pylist())
    return ids


def next_batch(out: Path) -> int:
    """The number of the next part file."""
    done = finished_batches(out)
    return max(done) + 1 if done else 0


def write_part(out: Path, batch: int, rows: Sequence[dict[str, Any]]) -> Path:
    """Write one batch's rows atomically (temporary file, fsync, rename)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = part_path(out, batch)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pylist(list(rows))
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read_rows(out: Path) -> list[dict[str, Any]]:
    """Every flight's row from the part files, sorted by flight id."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = []
    folder = out / PART_DIR
    for batch in sorted(finished_batches(out)):
        rows.extend(pq.read_table(folder / f"part-{batch:05d}.parquet").to_pylist())
    rows.sort(key=lambda r: r["flight_id"])
    return rows


def read_manifest(out: Path) -> dict[str, Any] | None:
    """The manifest of a campaign folder, or None when there is none."""
    p = out / MANIFEST
    if not p.exists():
        return None
    return json.loads(p.read_text(encoding="utf-8"))


def write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    """Write the manifest (atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, out / MANIFEST)


def clean_temporary(out: Path) -> int:
    """Remove part files a killed run left half-written; returns how many."""
    folder = out / PART_DIR
    if not folder.is_dir():
        return 0
    n = 0
    for p in folder.glob("*.tmp"):
        p.unlink()
        n += 1
    return n
