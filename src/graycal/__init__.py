"""graycal: camera-IMU calibration by graybox system identification.

Core numerics live in :mod:`graycal.geometry`, :mod:`graycal.models`, :mod:`graycal.sim` and
:mod:`graycal.estimate`; file formats in :mod:`graycal.data`; the command line in
:mod:`graycal.cli`. See ``docs/conventions.md`` for frames, units and time conventions.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    """``graycal.calibrate`` (:func:`graycal.workflow.calibrate`), imported on first use so that
    ``import graycal`` stays light."""
    if name == "calibrate":
        from graycal.workflow import calibrate

        return calibrate
    raise AttributeError(f"module 'graycal' has no attribute {name!r}")
