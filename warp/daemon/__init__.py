"""The warpd compositor daemon (``warpd serve``): the virtual display, the client sessions on the
wire, the refresh loop, its records. The client side is :mod:`warp.client`; the wire format is
:mod:`warp.protocol` (documented in docs/warpd-protocol.md).

The names below are loaded on first use (PEP 562), so that importing one light submodule (the
client library takes :func:`~warp.daemon.wire.default_socket_path` from :mod:`warp.daemon.wire`)
does not load the compositor and its GL modules with the package.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["Daemon", "ServeOptions", "VirtualDisplay", "load_display", "default_socket_path", "listen", "DaemonRunning", "IPD_M", "eye_pose"]

_HOME = {"VirtualDisplay": "headset", "load_display": "headset", "IPD_M": "server", "Daemon": "server",
         "ServeOptions": "server", "eye_pose": "server", "DaemonRunning": "wire", "default_socket_path": "wire",
         "listen": "wire"}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'warp.daemon' has no attribute {name!r}")
    return getattr(importlib.import_module(f"warp.daemon.{_HOME[name]}"), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
