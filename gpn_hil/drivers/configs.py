"""Backend configs: typed dataclasses, read from JSON files that name every setting they change."""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path


class ConfigError(ValueError):
    """A driver config that cannot be used; the message names the file, the field and the fix."""


def config_from_dict(cls, data: dict, source: str = "config"):
    """A `cls` config from a dict; unknown keys and bad values are refused, naming them."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a config is a JSON object of settings")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{source}: unknown setting(s) {unknown}; known: {sorted(known)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:  # ConfigError is a ValueError
        raise ConfigError(f"{source}: {exc}") from exc


def load_config(cls, path: str | Path | None):
    """A `cls` config from a JSON file, or the defaults when `path` is None."""
    if path is None:
        return cls()
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot read a JSON config: {exc}") from exc
    return config_from_dict(cls, data, str(path))
