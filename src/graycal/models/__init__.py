"""Sensor models: camera projection, rolling-shutter timing, IMU intrinsics, parameter records."""
