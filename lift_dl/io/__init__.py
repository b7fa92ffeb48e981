"""Reading captures and calibrations, writing datacubes."""
from .capture import (CameraCalibration, Capture, CaptureLayout, capture_geometry, correct_distortion,
                      layout_for, load_calibration, load_capture, minmax_normalize)
from .cube import CubeWriter, read_frames, read_metadata, sidecar_path, write_cube

__all__ = ["CameraCalibration", "Capture", "CaptureLayout", "CubeWriter", "capture_geometry", "correct_distortion", "layout_for",
           "load_calibration", "load_capture", "minmax_normalize", "read_frames", "read_metadata",
           "sidecar_path", "write_cube"]
