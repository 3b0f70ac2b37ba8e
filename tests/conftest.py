"""Shared fixtures: the bundled configuration, and YAML files derived from it for error tests."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config import Config, bundled_config_path, load_config


@pytest.fixture(scope="session")
def paper_config() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def bundled_tree() -> dict[str, Any]:
    return yaml.safe_load(bundled_config_path().read_text(encoding="utf-8"))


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
