"""Loading YAML files into validated config dataclasses.

Every config in the project is a dataclass that validates itself in ``__post_init__``; this module
only turns a YAML mapping into one, refusing keys the dataclass does not have so that a typo in a
YAML file is an error that names the file and the key rather than a silently ignored setting.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import typing
from pathlib import Path

import yaml


class ConfigError(ValueError):
    """A config file or value is invalid; the message names the file, the field and the value."""


def _shipped(env_var: str, *parts: str) -> Path:
    """A folder the repository ships: ``env_var`` wins; then the source tree's (a checkout); then the
    installed copy under ``<prefix>/share/defnet_ros`` (what ``pip install .`` lays out)."""
    env = os.environ.get(env_var)
    if env:
        return Path(env)
    source = Path(__file__).resolve().parent.parent.joinpath(*parts)
    if source.is_dir():
        return source
    return Path(sys.prefix).joinpath("share", "defnet_ros", *parts)


def config_dir() -> Path:
    """The folder of the shipped YAML files (``DEFNET_CONFIG_DIR``, ``config/``: see :func:`_shipped`)."""
    return _shipped("DEFNET_CONFIG_DIR", "config")


def default_model_dir() -> Path:
    """The shipped default model (``DEFNET_MODEL_DIR``, ``models/default``: see :func:`_shipped`)."""
    return _shipped("DEFNET_MODEL_DIR", "models", "default")


def resolve_config_path(name_or_path: str | os.PathLike) -> Path:
    """A path as given if it exists, else the file of that name in :func:`config_dir`."""
    path = Path(name_or_path)
    if path.exists():
        return path
    shipped = config_dir() / path
    if shipped.exists():
        return shipped
    raise ConfigError(f"config file {str(name_or_path)!r} not found (looked in . and {config_dir()})")


def load_yaml(name_or_path: str | os.PathLike) -> dict:
    """Read a YAML mapping; an empty file is an empty mapping."""
    path = resolve_config_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


T = typing.TypeVar("T")


def from_dict(cls: type[T], data: dict | None, where: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, recursing into nested dataclass fields.

    Unknown keys raise :class:`ConfigError` naming ``where`` (e.g. ``"config/sim.yaml: cloth"``) and
    the key; errors raised by the dataclass's own ``__post_init__`` are re-raised with ``where``.
    """
    data = {} if data is None else data
    label = where or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{label}: expected a mapping, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{label}: unknown field(s) {unknown}; known: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = from_dict(hint, value, f"{label}.{key}")
        elif typing.get_origin(hint) is tuple and isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{label}: {exc}") from exc


def load_config(cls: type[T], name_or_path: str | os.PathLike, section: str | None = None) -> T:
    """Load ``cls`` from a YAML file (optionally one top-level ``section`` of it)."""
    path = resolve_config_path(name_or_path)
    data = load_yaml(path)
    where = str(path)
    if section is not None:
        if section not in data:
            raise ConfigError(f"{path}: missing section {section!r}")
        data = data[section]
        where = f"{path}: {section}"
    return from_dict(cls, data, where)


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``condition`` holds (for ``__post_init__``)."""
    if not condition:
        raise ConfigError(message)
