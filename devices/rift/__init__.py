"""Oculus Rift DK1 and DK2 head trackers over USB HID, one concept per module:

- :mod:`devices.rift.protocol`: the report codec (input reports, feature reports), pure bytes;
- :mod:`devices.rift.timing`: :class:`ReportAssembler`, device counter → host-clock sample
  times and transport latency, with arrival times passed in;
- :mod:`devices.rift.driver`: :class:`RiftTracker`, the threaded hidapi driver, with an
  injected host clock.

Everything is importable from ``devices.rift`` as before the split.
"""

from devices.rift.driver import DeviceFactory, RiftTracker, TrackerNotFound, enumerate_trackers, open_tracker
from devices.rift.protocol import (
    CONFIG_AUTO_CALIBRATION,
    CONFIG_SENSOR_COORDINATES,
    CONFIG_USE_CALIBRATION,
    PRODUCT_IDS,
    VENDOR_ID,
    Model,
    ReportError,
    RiftReport,
    RiftSample,
    SensorConfig,
    SensorRange,
    decode_sensor_config,
    decode_sensor_range,
    encode_keep_alive,
    encode_sensor_config,
    parse_dk1_report,
    parse_dk2_report,
    parse_report,
)
from devices.rift.timing import LatencyStats, ReportAssembler

__all__ = [
    "VENDOR_ID", "PRODUCT_IDS", "Model", "ReportError", "TrackerNotFound",
    "RiftSample", "RiftReport", "parse_dk1_report", "parse_dk2_report", "parse_report",
    "SensorConfig", "SensorRange", "decode_sensor_config", "encode_sensor_config",
    "decode_sensor_range", "encode_keep_alive", "enumerate_trackers",
    "LatencyStats", "ReportAssembler", "RiftTracker", "open_tracker", "DeviceFactory",
    "CONFIG_USE_CALIBRATION", "CONFIG_AUTO_CALIBRATION", "CONFIG_SENSOR_COORDINATES",
]
