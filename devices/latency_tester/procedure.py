"""LibOVR 0.2's latency test (``LibOVR/Src/Util/Util_LatencyTest.cpp``) as a state machine on
an injected clock: every method takes *now* (int ns) and returns the feature reports to send;
nothing here reads a clock or touches a device.

The sequence (LibOVR's constants, ms): show black, settle 160, send calibrate(black), settle
160; show white, settle 160, send calibrate(white), settle 160; show black, settle 80 + a
random 0..79. Then each measurement: flip the colour shown (black to white or back) and, in the
same step, send start-test(target = the new colour), remembering *now*; "test started" must come
within 1000 ms (its arrival minus the send is that flip's USB round trip) and "colour detected"
within 4000 ms (its ``elapsed_ms`` is the device's figure); settle 80 + random 0..79 and flip
again. The first 4 measurements that did not time out are warm-ups, discarded; the test ends
when 10 black-to-white and 10 white-to-black have been counted. Result = the mean of the two
directions' mean elapsed + the mean round trip of the counted measurements.

Where m2p differs from LibOVR, on purpose: command ids count up (LibOVR always sends 1), so an
answer to an abandoned measurement is not taken for the current one; ``max_timeouts``
consecutive timeouts end the test with an error (LibOVR retries for ever), so a tester that never
answers is reported instead of waited for; and with ``display_feedback`` (a host that knows when
the panel showed the colour, as warpd does: :meth:`LatencyProcedure.shown`) every settle counts
from the photon time of the colour it waits on, not from the instant it was decided: LibOVR's
settle from the decision assumes the panel shows the colour at once, and a host whose refresh
runs late would calibrate "white" on a panel still black (the white level then equals the
black one and no white flip is ever detected: a flip every 4 s timeout).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from devices.latency_tester.protocol import (
    RGB,
    Button,
    Calibrate,
    ColorDetected,
    Configuration,
    DisplayReport,
    InputReport,
    StartTest,
    TestStarted,
    encode_calibrate,
    encode_configuration,
    encode_display,
    encode_start_test,
)

__all__ = ["BLACK", "WHITE", "THRESHOLD", "Timing", "Measurement", "TestResult", "LatencyProcedure"]

MS = 1_000_000
BLACK: RGB = (0, 0, 0)
WHITE: RGB = (255, 255, 255)
THRESHOLD: RGB = (128, 255, 255)
"""LibOVR's detection threshold: red within 128 of the target, green and blue ignored."""
DISPLAY_IDLE = DisplayReport(2, 0x40400040)      # three dashes (raw segments)
DISPLAY_MEASURING = DisplayReport(2, 0x40090040)
SETTLES = ("settle_black", "calibrated_black", "settle_white", "calibrated_white", "settle")
"""The states that wait a settle (the others wait a timeout: an answer from the tester)."""


@dataclass(frozen=True)
class Timing:
    """The procedure's waits and counts (LibOVR 0.2's values by default), ns and counts."""

    settle_pre_calibration_ns: int = 160 * MS
    settle_post_calibration_ns: int = 160 * MS
    settle_post_measurement_ns: int = 80 * MS
    settle_random_ns: int = 80 * MS          # plus a uniform whole number of ms in [0, this)
    samples_per_direction: int = 10
    warmups: int = 4
    timeout_test_started_ns: int = 1000 * MS
    timeout_color_detected_ns: int = 4000 * MS
    max_timeouts: int = 3                    # consecutive; m2p's addition (see the module docstring)


@dataclass
class Measurement:
    """One flip: its target, when start-test was sent and "test started" arrived (host ns), the
    device's elapsed ms, and whether it timed out; ``counted``: not a warm-up, in the result."""

    command_id: int
    target: RGB
    start_ns: int
    started_ns: int | None = None
    elapsed_ms: int | None = None
    detected: RGB | None = None
    timed_out: str | None = None       # "test started" | "colour detected"
    counted: bool = False

    @property
    def round_trip_ns(self) -> int | None:
        return None if self.started_ns is None else self.started_ns - self.start_ns

    @property
    def direction(self) -> str:
        return "black_to_white" if self.target == WHITE else "white_to_black"


def _stats_ms(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    return {"min": round(float(a.min()), 4), "mean": round(float(a.mean()), 4), "max": round(float(a.max()), 4),
            "count": int(a.size)}


@dataclass(frozen=True)
class TestResult:
    """The test's figures (ms): ``latency_ms`` = mean(black_to_white mean, white_to_black mean) +
    round_trip mean; each direction and the round trip with min, mean, max, count."""

    latency_ms: float
    black_to_white_ms: dict
    white_to_black_ms: dict
    round_trip_ms: dict
    timeouts: int
    measurements: tuple[Measurement, ...] = field(repr=False)

    def to_json(self) -> dict:
        return {"latency_ms": self.latency_ms, "black_to_white_ms": self.black_to_white_ms,
                "white_to_black_ms": self.white_to_black_ms, "round_trip_ms": self.round_trip_ms,
                "timeouts": self.timeouts,
                "measurements": [{"command_id": m.command_id, "direction": m.direction, "counted": m.counted,
                                  "start_ns": m.start_ns, "round_trip_ms": None if m.round_trip_ns is None else m.round_trip_ns / 1e6,
                                  "elapsed_ms": m.elapsed_ms, "timed_out": m.timed_out} for m in self.measurements]}


def result_of(measurements: list[Measurement], timing: Timing) -> TestResult | None:
    """The result once enough measurements are in (None before): warm-ups skipped, then the first
    ``samples_per_direction`` of each direction; marks the counted ones."""
    answered = [m for m in measurements if m.timed_out is None and m.elapsed_ms is not None]
    b2w: list[Measurement] = []
    w2b: list[Measurement] = []
    for m in answered[timing.warmups:]:
        side = b2w if m.target == WHITE else w2b
        if len(side) < timing.samples_per_direction:
            side.append(m)
    if len(b2w) < timing.samples_per_direction or len(w2b) < timing.samples_per_direction:
        return None
    for m in b2w + w2b:
        m.counted = True
    rtt = [m.round_trip_ns / 1e6 for m in b2w + w2b]
    up, down = _stats_ms([m.elapsed_ms for m in b2w]), _stats_ms([m.elapsed_ms for m in w2b])
    trip = _stats_ms(rtt)
    latency = 0.5 * (up["mean"] + down["mean"]) + float(np.mean(rtt))
    return TestResult(round(latency, 4), up, down, trip, sum(m.timed_out is not None for m in measurements),
                      tuple(measurements))


class LatencyProcedure:
    """The test as a state machine. ``attach(now)`` once (configuration and display reports),
    ``begin(now)`` to run a test (or a button report while idle), then at every refresh
    ``step(now)`` (timers, and the flip: the colour to show is :attr:`color` after it) and
    ``feed(report, arrival_ns)`` for each input report. Each returns the feature reports to send,
    in order. :attr:`result` is set when a test completes, :attr:`error` when it gave up.

    ``rng``: the randomised settle (one ``numpy.random.Generator`` per run). ``display_feedback``:
    the host calls :meth:`shown` when the colour reaches the panel, and each settle lasts its time
    from then (see the module docstring); without it, from the step that set the colour
    (LibOVR's)."""

    def __init__(self, rng: np.random.Generator, timing: Timing = Timing(), *, display_feedback: bool = False) -> None:
        self.rng, self.timing = rng, timing
        self.display_feedback = bool(display_feedback)
        self.shown_ns: int | None = None          # when the colour now drawn reached the panel (None: not yet)
        self._settle_ns = 0                       # the running wait's length, when it is a settle
        self.state = "idle"
        self.color: RGB | None = None
        self.measurements: list[Measurement] = []
        self.result: TestResult | None = None
        self.error: str | None = None
        self.flipped: Measurement | None = None   # the measurement whose flip the last step made
        self.stale = 0                            # answers to another command id, ignored
        self._deadline: int | None = None
        self._command = 0
        self._timeouts_in_row = 0

    # -- what the host calls
    def attach(self, now_ns: int) -> list[bytes]:
        return [encode_configuration(Configuration(False, THRESHOLD)), encode_display(DISPLAY_IDLE)]

    def begin(self, now_ns: int) -> list[bytes]:
        if self.state not in ("idle", "done", "failed"):
            return []
        self.measurements, self.result, self.error, self._timeouts_in_row = [], None, None, 0
        self._show(BLACK)
        self._wait("settle_black", now_ns, self.timing.settle_pre_calibration_ns)
        return []

    def shown(self, at_ns: int) -> None:
        """The colour now drawn reached the panel at ``at_ns`` (the photon time the tester sees;
        the first call after a change counts)."""
        if self.shown_ns is None and self.color is not None:
            self.shown_ns = int(at_ns)

    def step(self, now_ns: int) -> list[bytes]:
        """Timers that expired by ``now_ns``, then the flip when one is due."""
        self.flipped = None
        out: list[bytes] = []
        t = self.timing
        if self._due(now_ns):
            s = self.state
            if s == "settle_black":
                out.append(encode_calibrate(Calibrate(BLACK)))
                self._wait("calibrated_black", now_ns, t.settle_post_calibration_ns)
            elif s == "calibrated_black":
                self._show(WHITE)
                self._wait("settle_white", now_ns, t.settle_pre_calibration_ns)
            elif s == "settle_white":
                out.append(encode_calibrate(Calibrate(WHITE)))
                self._wait("calibrated_white", now_ns, t.settle_post_calibration_ns)
            elif s == "calibrated_white":
                self._show(BLACK)
                self._settle(now_ns)
            elif s == "settle":
                self._go("flip", None)
            elif s in ("wait_started", "wait_detected"):
                self.measurements[-1].timed_out = "test started" if s == "wait_started" else "colour detected"
                self._timeouts_in_row += 1
                if self._timeouts_in_row >= t.max_timeouts:
                    self.error = (f"no '{self.measurements[-1].timed_out}' answer within "
                                  f"{(t.timeout_test_started_ns if s == 'wait_started' else t.timeout_color_detected_ns) // MS} ms, "
                                  f"{self._timeouts_in_row} times in a row: is the tester on the patch and plugged in?")
                    return out + self._fail()
                self._settle(now_ns)
        if self.state == "flip":
            self._show(WHITE if self.color == BLACK else BLACK)
            self._command = self._command % 0xFFFF + 1
            m = Measurement(self._command, self.color, now_ns)
            self.measurements.append(m)
            self.flipped = m
            out += [encode_start_test(StartTest(m.command_id, m.target)), encode_display(DISPLAY_MEASURING)]
            self._go("wait_started", now_ns + t.timeout_test_started_ns)
        return out

    def feed(self, report: InputReport, arrival_ns: int) -> list[bytes]:
        """An input report that reached the host at ``arrival_ns``."""
        if isinstance(report, Button):
            return self.begin(arrival_ns) if self.state in ("idle", "done", "failed") else []
        m = self.measurements[-1] if self.measurements else None
        if isinstance(report, TestStarted) and self.state == "wait_started":
            if report.command_id != m.command_id:
                self.stale += 1
                return []
            m.started_ns = arrival_ns
            self._go("wait_detected", arrival_ns + self.timing.timeout_color_detected_ns)
            return []
        if isinstance(report, ColorDetected) and self.state == "wait_detected":
            if report.command_id != m.command_id:
                self.stale += 1
                return []
            m.elapsed_ms, m.detected = report.elapsed_ms, report.detected
            self._timeouts_in_row = 0
            result = result_of(self.measurements, self.timing)
            if result is not None:
                self.result = result
                self.color, self.shown_ns = None, None
                self._go("done", None)
                return [encode_display(DisplayReport(1, int(result.latency_ms)))]
            self._settle(arrival_ns)
            return [encode_display(DISPLAY_IDLE)]
        if isinstance(report, (TestStarted, ColorDetected)):
            self.stale += 1
        return []

    def abort(self, why: str) -> list[bytes]:
        """End the test now with ``why`` as its error (the device went away, ...)."""
        self.error = why
        return self._fail()

    @property
    def running(self) -> bool:
        return self.state not in ("idle", "done", "failed")

    # -- internals
    def _go(self, state: str, deadline: int | None) -> None:
        self.state, self._deadline, self._settle_ns = state, deadline, 0

    def _wait(self, state: str, now_ns: int, settle_ns: int) -> None:
        """A settle of ``settle_ns``: from ``now_ns``, and with display feedback from the
        colour's photon time too."""
        self._go(state, now_ns + settle_ns)
        self._settle_ns = settle_ns

    def _due(self, now_ns: int) -> bool:
        if self._deadline is None or now_ns < self._deadline:
            return False
        if self.display_feedback and self.state in SETTLES:
            return self.shown_ns is not None and now_ns >= self.shown_ns + self._settle_ns
        return True

    def _show(self, color: RGB) -> None:
        if color != self.color:
            self.color, self.shown_ns = color, None

    def _settle(self, now_ns: int) -> None:
        t = self.timing
        extra = int(self.rng.integers(0, max(1, t.settle_random_ns // MS))) * MS if t.settle_random_ns else 0
        self._wait("settle", now_ns, t.settle_post_measurement_ns + extra)

    def _fail(self) -> list[bytes]:
        self.color, self.shown_ns = None, None
        self._go("failed", None)
        return [encode_display(DISPLAY_IDLE)]
