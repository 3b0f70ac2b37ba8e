"""pytest plugin of the loopback test kit (:mod:`companion.testing`), entry point ``pytest11: loopback``.

Installed with the package, pytest loads it by itself; from a source tree (``PYTHONPATH=src``) load it
with ``-p companion.testing.pytest_plugin`` or, in a ``conftest.py``, with :func:`register`. Loading it
costs nothing worth measuring: it imports the standard library and :mod:`companion.testing`, which
imports nothing heavy until a flight is judged.

Fixtures
--------
loopback
    ``loopback(name="flight", **options)`` flies one flight (:func:`companion.testing.fly`) into
    ``tmp_path / name`` and returns its :class:`~companion.testing.FlightResult`. Per test, so that
    pytest-xdist workers share nothing; pytest keeps the folder (``--basetemp DIR`` puts it where CI
    can upload it).
sim_bridge_process
    ``sim_bridge_process(port=None, args=(), **kw)`` starts ``sim-bridge`` sending to ``port`` (your
    client's, bound first on port 0) and returns the running :class:`~companion.testing.SimBridgeProcess`
    (``.url``, ``.pid``, ``.stop()``, ``.output()``); every one is stopped when the test ends.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from companion import testing

PLUGIN_NAME = "loopback"


def register(config: pytest.Config) -> None:
    """Register this plugin unless pytest already has it (installed: the ``pytest11`` entry point).

    Call it from a ``conftest.py``'s ``pytest_configure`` so that one suite works both installed and
    from ``PYTHONPATH=src`` without registering the plugin twice.
    """
    import sys

    pm = config.pluginmanager
    if pm.get_plugin(PLUGIN_NAME) is None and not pm.is_blocked(PLUGIN_NAME) \
            and not pm.is_registered(sys.modules[__name__]):
        pm.register(sys.modules[__name__], PLUGIN_NAME)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "loopback: a test that flies sim-bridge and the companion over UDP")


@pytest.fixture
def loopback(tmp_path: Path) -> Callable[..., testing.FlightResult]:
    """Fly one loopback flight into ``tmp_path / name``; returns its FlightResult."""

    def fly(name: str = "flight", **options: Any) -> testing.FlightResult:
        return testing.fly(tmp_path / name, name=options.pop("label", name), **options)

    return fly


@pytest.fixture
def sim_bridge_process(tmp_path: Path) -> Iterator[Callable[..., testing.SimBridgeProcess]]:
    """Start ``sim-bridge`` processes for the test's own MAVLink code; all stopped at the test's end."""
    started: list[testing.SimBridgeProcess] = []

    def start(port: int | None = None, args: tuple[str, ...] | list[str] = (), **kw: Any) -> testing.SimBridgeProcess:
        kw.setdefault("log", tmp_path / f"sim_bridge_{len(started)}.log")
        sim = testing.SimBridgeProcess(port, args, **kw)
        started.append(sim)
        return sim

    try:
        yield start
    finally:
        for sim in started:
            sim.stop(grace=30.0)
            sim.close()
