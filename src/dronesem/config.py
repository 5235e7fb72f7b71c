"""Configuration: defaults from configs/default.yaml, a user file, --set overrides.

Types come from the defaults: a user value must have the default's type (an
int is accepted where a float is expected); an empty mapping in the defaults
is free-form. An unknown key or a wrong type raises ConfigError naming the key;
a value outside what a section allows (``dronesem.settings``) does too.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Iterable

import yaml

PROJECT_ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = Path(os.environ.get("DRONESEM_CONFIG_DIR", PROJECT_ROOT / "configs"))
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"


class ConfigError(ValueError):
    """A wrong config key or value; the message names the key and the fix."""


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping"}.get(type(v), type(v).__name__)


# Keys that were moved: a config that still has one is told where it went, and why.
_ONE_TILT = "one camera tilt for depth, the pad check and the approach"
MOVED = {
    "depth.camera_pitch_deg": ("camera.pitch_deg", _ONE_TILT),
    "mission.camera_pitch_deg": ("camera.pitch_deg", _ONE_TILT),
    "detector.floor_window_s": ("camera.floor_window_s",
                                "the camera's height over the floor, for the detector and the depth process alike"),
}


def _check(default: Any, value: Any, key: str) -> Any:
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"config key {key!r} must be a mapping, got {value!r}")
        if not default:  # free-form
            return copy.deepcopy(value)
        out = copy.deepcopy(default)
        for k, v in value.items():
            sub = f"{key}.{k}" if key else str(k)
            if k not in default and sub in MOVED:
                new, why = MOVED[sub]
                raise ConfigError(f"config key {sub!r} is now {new!r} ({why}); rename it")
            if k not in default:
                close = [d for d in default if d.startswith(str(k)[:3])]
                hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(default)}"
                raise ConfigError(f"unknown config key {sub!r}{hint}")
            out[k] = _check(default[k], v, sub)
        return out
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be true or false, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key!r} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {key!r} must be an integer, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            hint = " (YAML reads bare on/off/yes/no as booleans: quote the value)" \
                if isinstance(value, bool) else ""
            raise ConfigError(f"config key {key!r} must be a string, got {value!r}{hint}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(f"config key {key!r} must be a list, got {value!r}")
        return value
    if default is None:
        return value
    raise ConfigError(f"config key {key!r}: unsupported default type {_type_name(default)}")


def read_yaml(path: str | os.PathLike, what: str = "config file",
              missing: str = "check the --config path",
              expect: str = "a mapping at the top level", shown: str | None = None,
              allow_empty: bool = False) -> dict:
    """A YAML file that must hold a mapping; every failure is one ConfigError
    line naming the file (``shown``, default the path) and the fix."""
    name = str(path) if shown is None else shown
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} {name!r} not found; {missing}") from None
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0] if str(e) else "syntax error"
        raise ConfigError(f"{what} {name!r} is not valid YAML: {first}") from None
    if data is None and allow_empty:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{what} {name!r} must hold {expect}")
    return data


def _read_yaml(path: Path) -> dict:
    return read_yaml(path, allow_empty=True)


def defaults() -> dict:
    return _read_yaml(DEFAULT_CONFIG)


def _apply_set(tree: dict, item: str) -> None:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected dotted.key=value, e.g. --set camera.fps=15")
    key, raw = item.split("=", 1)
    key = key.strip()
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    parts = key.split(".")
    node = tree
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key!r}: {p!r} is not a section")
    node[parts[-1]] = value


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and out[k]:
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(path: str | os.PathLike | None = None, overrides: Iterable[str] = ()) -> dict:
    """The validated configuration: defaults, then the file at ``path``, then ``overrides``.

    Beyond keys and types, the typed sections (``dronesem.settings``: allowed
    values, ranges) are built once here, so a wrong value stops the start."""
    from . import settings  # it needs ConfigError from here

    base = defaults()
    user: dict = _read_yaml(Path(path)) if path else {}
    for item in overrides:
        _apply_set(user, item)
    config = _check(base, _merge({}, user), "") if user else copy.deepcopy(base)
    settings.load(config)
    return config


def resolve_path(p: str | os.PathLike) -> Path:
    """A config path: absolute, or relative to the current folder, else to the project."""
    path = Path(p).expanduser()
    if path.is_absolute() or path.exists():
        return path
    return PROJECT_ROOT / path


def get(config: dict, dotted: str) -> Any:
    node: Any = config
    for p in dotted.split("."):
        node = node[p]
    return node
