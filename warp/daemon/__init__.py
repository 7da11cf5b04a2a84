"""The warpd compositor daemon (``warpd serve``): the virtual display, the client sessions on the
wire, the refresh loop, its records. The client side is :mod:`warp.client`; the wire format is
:mod:`warp.protocol` (documented in docs/warpd-protocol.md)."""

from warp.daemon.headset import VirtualDisplay, load_display
from warp.daemon.server import IPD_M, Daemon, ServeOptions, eye_pose
from warp.daemon.wire import DaemonRunning, default_socket_path, listen

__all__ = ["Daemon", "ServeOptions", "VirtualDisplay", "load_display", "default_socket_path", "listen", "DaemonRunning", "IPD_M", "eye_pose"]
