"""Classical reconstructions: FBP, FISTA (TV / L1), Richardson-Lucy, point-source calibration."""
from .backprojection import angular_weights, fbp, ramp_filter, ramp_kernel
from .calibration import Calibration, calibrate_point_source, estimate_shifts
from .deconv import PsfBlur, blur, richardson_lucy
from .iterative import FistaInfo, data_scale, fista
from .regularizers import (gradient, gradient_adjoint, l1_norm, prox_l1, prox_tv, smooth_tv_gradient, tv_norm,
                          weighted_prox_tv)

__all__ = ["angular_weights", "blur", "Calibration", "calibrate_point_source", "data_scale",
           "estimate_shifts", "fbp", "fista", "FistaInfo", "gradient", "gradient_adjoint", "l1_norm",
           "prox_l1", "prox_tv", "PsfBlur", "ramp_filter", "ramp_kernel", "richardson_lucy",
           "smooth_tv_gradient", "tv_norm", "weighted_prox_tv"]
