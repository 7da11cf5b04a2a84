"""The Oculus Latency Tester (DK1 era) over USB HID, one concept per module:

- :mod:`devices.latency_tester.protocol`: the report codec, pure bytes (firmware layouts);
- :mod:`devices.latency_tester.procedure`: LibOVR 0.2's test as a state machine on an injected clock;
- :mod:`devices.latency_tester.driver`: :class:`LatencyTester`, the threaded hidapi device path.
"""

from devices.latency_tester.driver import LatencyTester, TesterNotFound, enumerate_testers, open_tester, tester_path
from devices.latency_tester.procedure import BLACK, THRESHOLD, WHITE, LatencyProcedure, Measurement, TestResult, Timing
from devices.latency_tester.protocol import (
    PRODUCT_ID,
    VENDOR_ID,
    Button,
    Calibrate,
    ColorDetected,
    Configuration,
    DisplayReport,
    ReportError,
    Samples,
    StartTest,
    TestStarted,
    decode_feature,
    decode_input,
    encode_calibrate,
    encode_configuration,
    encode_display,
    encode_start_test,
)

__all__ = [
    "VENDOR_ID", "PRODUCT_ID", "ReportError", "Configuration", "Calibrate", "StartTest", "DisplayReport",
    "Samples", "ColorDetected", "TestStarted", "Button", "encode_configuration", "encode_calibrate",
    "encode_start_test", "encode_display", "decode_feature", "decode_input", "BLACK", "WHITE", "THRESHOLD",
    "Timing", "Measurement", "TestResult", "LatencyProcedure", "LatencyTester", "TesterNotFound",
    "enumerate_testers", "open_tester", "tester_path",
]
