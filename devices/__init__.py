"""devices/: what the head does, measured. Samples, traces and replay, HID and serial tracker
drivers, fusion, prediction and pose history. Imports neither warp/ nor latency/.

The package namespace holds the types every layer needs; the rest lives in its module:
devices.fusion, devices.predict, devices.history, devices.tracker, devices.replay,
devices.recorder, devices.sources (open_source), devices.rift, devices.serial_imu.
"""

from devices.errors import DeviceError, M2PError
from devices.readers import load_trace
from devices.samples import IMU_DTYPE, POSE_DTYPE, IMUSample, PoseSample
from devices.source import DeviceEvent, SampleSource, SourceBase
from devices.trace_format import TimeOrderError, Trace, TraceError, write_trace

__all__ = ["DeviceError", "M2PError", "IMUSample", "PoseSample", "IMU_DTYPE", "POSE_DTYPE",
           "SampleSource", "SourceBase", "DeviceEvent", "Trace", "TraceError", "TimeOrderError",
           "load_trace", "write_trace"]
