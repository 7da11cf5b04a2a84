"""devices/: what the head does, measured. Samples, traces and replay, HID and serial tracker
drivers, fusion, prediction and pose history. Imports neither warp/ nor latency/."""

from devices.errors import DeviceError, M2PError
from devices.samples import IMU_DTYPE, POSE_DTYPE, IMUSample, PoseSample

__all__ = ["DeviceError", "M2PError", "IMUSample", "PoseSample", "IMU_DTYPE", "POSE_DTYPE"]
