"""Lockstep flights log the same bits as when their digests were recorded (issue 20).

A speed change must not move a single logged number: each flight below (``sim-bridge --lockstep`` and
``companion run --arm --log`` as two processes over UDP, the bundled scenario and landing) is flown
and its flight log and truth log (to the flight log's last row) hashed with
:meth:`companion.testing.FlightResult.log_digests`, against ``data/lockstep_digests.json``.

Bit-identity holds on one machine architecture and one set of numerical libraries: where they differ
from those the digests were recorded with, the test is skipped and says so. After a change that is
meant to move the logs (a controller or simulator change, not a speed change), record them again with
``PYTHONPATH=src python tests/test_lockstep_digests.py`` and say in the commit why they moved.
"""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path
from typing import Any

import pytest

from companion.testing import FlightResult, fly

DIGESTS = Path(__file__).parent / "data" / "lockstep_digests.json"
SIH_VEHICLE = Path(__file__).resolve().parents[1] / "src" / "companion" / "data" / "sih_vehicle.yaml"

#: name: the flight's options (companion.testing.fly's keywords)
FLIGHTS: dict[str, dict[str, Any]] = {
    "hgo_motors": {"output": "motors"},            # the paper's path
    "hgo_rates": {"output": "rates"},              # the default rates path: Smith + preview, extended HGO
    # the calibrated PX4 (SIH airframe, EKF2, its heading reset followed and held), the defaults
    "sih_rates": {"output": "rates", "sim_config": SIH_VEHICLE},
}


def versions() -> dict[str, str]:
    """What the logged bits depend on beyond the code: architecture, Python, the numerical libraries."""
    from importlib.metadata import version
    return {"machine": platform.machine(), "python": ".".join(platform.python_version_tuple()[:2]),
            **{package: version(package) for package in ("numpy", "scipy", "pymavlink")}}


def fly_for_digest(name: str, folder: Path) -> FlightResult:
    result = fly(folder, name=name, **FLIGHTS[name])
    assert result.ok, result.describe()
    assert result.lockstep_fallbacks == 0, result.describe()   # a fallback would make it a wall-clock flight
    return result


@pytest.mark.parametrize("name", sorted(FLIGHTS))
def test_the_lockstep_logs_are_those_recorded(name: str, tmp_path: Path) -> None:
    recorded = json.loads(DIGESTS.read_text())
    if recorded["versions"] != versions():
        pytest.skip(f"digests recorded with {recorded['versions']}, this is {versions()}: "
                    f"record them here with `python {Path(__file__).name}`")
    digests = fly_for_digest(name, tmp_path / name).log_digests()
    assert digests == recorded["flights"][name], (
        f"{name}: the logs moved (the flight log is {digests['flight'][:16]}, recorded "
        f"{recorded['flights'][name]['flight'][:16]}); a speed change must not move them")


def main() -> None:
    """Fly every flight and write their digests (and what they were recorded with) to DIGESTS."""
    import tempfile
    flights = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in sorted(FLIGHTS):
            flights[name] = fly_for_digest(name, Path(tmp) / name).log_digests()
            print(f"{name}: flight {flights[name]['flight'][:16]}, truth {flights[name]['truth'][:16]}")
    DIGESTS.write_text(json.dumps({"versions": versions(), "flights": flights}, indent=2) + "\n")
    print(f"written {DIGESTS}")


if __name__ == "__main__":
    sys.exit(main())
