"""Shared fixtures: the bundled configuration, and YAML files derived from it for error tests."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config import Config, load_config, read_config_tree


@pytest.fixture(scope="session")
def paper_config() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def bundled_tree() -> dict[str, Any]:
    """The bundled file as data, its ``autopilot: NAME`` profile reference expanded (tests edit keys in it)."""
    return read_config_tree()


@pytest.fixture
def write_config(tmp_path: Path, bundled_tree: dict[str, Any]) -> Callable[..., Path]:
    """Write the bundled file with ``edit(tree)`` applied; returns its path."""

    def write(edit: Callable[[dict[str, Any]], None], name: str = "vehicle.yaml") -> Path:
        tree = copy.deepcopy(bundled_tree)
        edit(tree)
        path = tmp_path / name
        path.write_text(yaml.safe_dump(tree, sort_keys=False), encoding="utf-8")
        return path

    return write


def pytest_configure(config: pytest.Config) -> None:
    # the loopback kit's plugin: the entry point registers it when the package is installed; from
    # PYTHONPATH=src this does (once, either way)
    from companion.testing.pytest_plugin import register

    register(config)
