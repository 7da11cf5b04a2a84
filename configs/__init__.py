"""Locates and reads the TOML configs shipped with m2p (headsets, pipelines).

A config is named either by a path to a file, or by its name inside ``configs/<kind>/``
(``find("headsets", "dk2")``, ``find("pipelines", "carmack/vsync")``, or just ``"vsync"``:
names are searched recursively). The files are installed with the package, so names work
from any folder.

:mod:`configs.headsets` is the one validated loader of headset files (latency/ and warp/ use
it); :mod:`configs.schema` holds what a config key is and the one check of a value against it.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from devices.errors import M2PError
from devices.files import file_problem

__all__ = ["ConfigError", "find", "load", "names", "config_root"]


class ConfigError(M2PError):
    """A config that is missing, malformed, or holds a bad key; ``where`` is ``FILE: key.path``."""


def config_root() -> Path:
    """The folder holding the shipped configs."""
    return Path(str(resources.files(__name__)))


def names(kind: str) -> list[str]:
    """Every shipped config name of a kind, like ``["carmack/afr", ...]``, sorted."""
    root = config_root() / kind
    return sorted(p.relative_to(root).with_suffix("").as_posix() for p in root.rglob("*.toml"))


def find(kind: str, name: str) -> Path:
    """The path of config ``name`` of ``kind``: an existing file path, or a shipped name."""
    path = Path(name)
    if path.suffix == ".toml" or path.exists():
        if (problem := file_problem(path, "config file")):
            raise ConfigError(str(path), problem)
        return path
    root = config_root() / kind
    exact = root / f"{name}.toml"
    if exact.is_file():
        return exact
    matches = sorted(root.rglob(f"{Path(name).name}.toml"))
    if len(matches) == 1:
        return matches[0]
    known = ", ".join(names(kind)) or "none"
    if matches:
        raise ConfigError(name, f"ambiguous {kind[:-1]} name; one of: {known}")
    raise ConfigError(name, f"unknown {kind[:-1]}; known: {known}")


def load(kind: str, name: str) -> tuple[Path, dict[str, Any]]:
    """Find and parse a config; returns its path and its table. Malformed TOML is a ConfigError."""
    path = find(kind, name)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ConfigError(str(path), err.strerror or str(err)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise ConfigError(f"{path}:{line}", f"not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}): "
                          "a config must be a TOML text file") from None
    try:
        return path, tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), f"malformed TOML: {err}") from None
