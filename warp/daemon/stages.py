"""The stage times of each streamed frame the refresh loop took, in ALVR's names (its
``statistics.rs``, server and client), measured per frame:

* ``game_ms``: the server's render (render end − render start, server clock);
* ``encoder_ms``: encode end − encode start (server clock);
* ``network_ms``: what is left of the round trip, both directions, as ALVR infers it: (frame
  arrived − pose sent, daemon clock) − (frame sent − pose arrived, server clock); the emulated
  link's delay in both directions is in it;
* ``decode_ms``: decoded − received (the frame's release from the emulated link, daemon
  clock): ALVR's "video packet received" to "decoded", the wait for the decoder thread in it;
* ``decoder_queue_ms``: from decoded to taken by the refresh loop (daemon clock): ALVR's
  decoded → dequeued.

Each is one entry per frame taken (frames superseded before a refresh took them are not shown
and not counted). :meth:`StageLog.summary` gives each as {p50, p99, max, mean} (ms);
:meth:`StageLog.csv_text` every kept frame's, one row each (ms), with ``decode_work_ms`` (decode
end − decode start: the decoder's own time, what the model's ``decoder.ms`` is) and
``server_other_ms`` (the server's time from the pose read to the frame sent that is neither
render nor encode: reading, converting, packing; the model's ``server.compositor_ms``) and
``downlink_ms`` (frame read by the daemon − frame sent by the server: a difference across the two
clocks, meaningful only where they are one, as on the one machine bench/warpd_stream.py runs
both on; the model's ``network.one_way_ms`` there) after them.
"""

from __future__ import annotations

import numpy as np

from warp.daemon.records import percentiles_ms

__all__ = ["StageLog", "STAGES", "CSV_COLUMNS", "stage_times_ns"]

STAGES = ("game_ms", "encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms")
CSV_COLUMNS = STAGES + ("decode_work_ms", "server_other_ms", "downlink_ms")


def stage_times_ns(frame, taken_ns: int) -> tuple[int, ...]:
    """The :data:`CSV_COLUMNS` of a :class:`warp.stream.source.StreamedFrame` taken at
    ``taken_ns`` (the first five: :data:`STAGES`)."""
    m = frame.msg
    network = (frame.received_ns - m.sent_client) - (m.sent - m.pose_received)
    game, encoder = m.render_end - m.render_start, m.encode_end - m.encode_start
    return (game, encoder, network, frame.decode_end_ns - frame.received_ns, taken_ns - frame.decode_end_ns,
            frame.decode_end_ns - frame.decode_start_ns, max(1, (m.sent - m.pose_received) - game - encoder),
            frame.received_ns - m.sent)


class StageLog:
    """The last ``capacity`` frames' stage times (ns)."""

    def __init__(self, capacity: int = 65536) -> None:
        self._t = np.zeros((int(capacity), len(CSV_COLUMNS)), np.int64)
        self.count = 0

    def add(self, times_ns: tuple[int, ...]) -> None:
        """One frame's :data:`CSV_COLUMNS` (ns)."""
        self._t[self.count % len(self._t)] = times_ns
        self.count += 1

    def _kept(self) -> np.ndarray:
        n = min(self.count, len(self._t))
        return self._t[(self.count - n + np.arange(n)) % len(self._t)]

    def csv_text(self) -> str:
        """The kept frames' stage times, oldest first: a header of :data:`CSV_COLUMNS`, then one
        row of ms per frame taken (``warpd serve --source --stats-out RUN.json`` writes it as
        ``RUN-stages.csv``; ``vr-latency`` reads a column as an empirical distribution)."""
        rows = "".join(",".join(f"{x / 1e6:.6f}" for x in row) + "\n" for row in self._kept().tolist())
        return ",".join(CSV_COLUMNS) + "\n" + rows

    def summary(self, last: int | None = None) -> dict:
        n = min(self.count, len(self._t))
        idx = (self.count - n + np.arange(n)) % len(self._t)
        if last is not None:
            idx = idx[-last:] if last > 0 else idx[:0]
        return {name: percentiles_ms(self._t[idx, i]) for i, name in enumerate(STAGES)}
