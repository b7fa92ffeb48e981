"""Reading captures and calibrations, writing datacubes."""
from .capture import (CameraCalibration, Capture, CaptureLayout, correct_distortion, load_calibration,
                      load_capture, minmax_normalize)
from .cube import CubeWriter, read_frames, read_metadata, sidecar_path, write_cube

__all__ = ["CameraCalibration", "Capture", "CaptureLayout", "CubeWriter", "correct_distortion",
           "load_calibration", "load_capture", "minmax_normalize", "read_frames", "read_metadata",
           "sidecar_path", "write_cube"]
