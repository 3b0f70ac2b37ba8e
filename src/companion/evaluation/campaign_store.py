"""The campaign's results on disk: a Parquet dataset of part files and a manifest (DESIGN §6).

``OUT/flights/part-NNNNN.parquet`` holds batch NNNNN, flights ``NNNNN·B … NNNNN·B + B − 1`` (B the
spec's batch size), written to a temporary name and renamed once complete, so a killed campaign leaves
only whole part files and ``--resume`` flies exactly the batches that have none. ``OUT/campaign.json``
records what decides the flights (the spec's digest and text, the configuration, the number of
flights) so that a resume continues the same campaign and a replay draws the same flight.
pyarrow is imported only here (the ``campaign`` extra).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PART_DIR = "flights"
MANIFEST = "campaign.json"
_PART = re.compile(r"^part-(\d{5,})\.parquet$")


def part_path(out: Path, batch: int) -> Path:
    """Where batch ``batch`` is written."""
    return out / PART_DIR / f"part-{batch:05d}.parquet"


def batches(flights: int, batch_size: int) -> list[list[int]]:
    """Flight ids of every batch: batch k holds k·B … min((k+1)·B, flights) − 1."""
    return [list(range(k, min(k + batch_size, flights))) for k in range(0, flights, batch_size)]


def finished_batches(out: Path) -> set[int]:
    """Batches that have a complete part file (temporary files of a killed run are not counted)."""
    folder = out / PART_DIR
    if not folder.is_dir():
        return set()
    done = set()
    for p in folder.iterdir():
        m = _PART.match(p.name)
        if m:
            done.add(int(m.group(1)))
    return done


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
