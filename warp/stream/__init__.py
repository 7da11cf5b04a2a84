"""Streamed frames: ``warpd stream-server`` renders and encodes at the poses a daemon sends up;
``warpd serve --source tcp://HOST:PORT`` decodes and warps them (docs/streaming.md).

* :mod:`warp.stream.wire`: the messages, every length and field checked before it is read;
* :mod:`warp.stream.auth`: the key file and the mutual challenge and response (HMAC-SHA256);
* :mod:`warp.stream.channel`: one end of a connection, read message by message with deadlines;
* :mod:`warp.stream.link`: the emulated link (delay, jitter, loss), time passed in, and
  :mod:`warp.stream.relay`: the process that applies it to a connection;
* :mod:`warp.stream.server`: the stream server; :mod:`warp.stream.source`: the daemon's source.

The per-frame stage times (ALVR's names) the daemon reports are :mod:`warp.daemon.stages`.
"""

__all__ = ["wire", "auth", "channel", "link", "relay", "server", "source"]
