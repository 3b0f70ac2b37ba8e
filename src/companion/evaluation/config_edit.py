"""Edited copies of a loaded configuration, and its sections as plain YAML-ready data.

The comparison conditions and the campaign's draws change a few values of a validated
:class:`companion.config.Config`; :func:`with_values` does that on the frozen dataclasses by dotted key
(``sim.sensors.attitude.noise_std``), :func:`config_tree` gives the sections back as plain data for
the configuration files a replay writes (``load_config`` reads them back to the same values).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from companion.config import Config


def _replace(obj: Any, parts: list[str], value: Any) -> Any:
    head = parts[0]
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        raise KeyError(f"no key {head!r} in {type(obj).__name__}")
    if len(parts) == 1:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: _replace(getattr(obj, head), parts[1:], value)})


def get_value(config: Config, dotted: str) -> Any:
    """The value at ``dotted`` (``vehicle.inertia.xx``)."""
    obj: Any = config
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def with_values(config: Config, values: Mapping[str, Any]) -> Config:
    """A copy of ``config`` with each dotted key set to its value.

    Raises
    ------
    KeyError
        A key that the schema does not have (a bug in the caller, not a user's mistake).
    """
    for dotted, value in values.items():
        config = _replace(config, dotted.split("."), value)
    return config


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def config_tree(config: Config, sections: tuple[str, ...] = ("vehicle", "autopilot", "controller", "sim")
                ) -> dict[str, Any]:
    """The chosen sections as plain data (mappings, lists, numbers, strings), ready for ``yaml.safe_dump``."""
    return {name: _plain(dataclasses.asdict(getattr(config, name))) for name in sections}
