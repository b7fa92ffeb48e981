"""The public entry points exactly as the project's documentation shows them."""
import numpy as np
import torch

from lift_dl.geometry import LiftGeometry
from lift_dl.operator import LiftOperator
from lift_dl.recon import fbp, fista


def test_documented_entry_points_run_as_written():
    g = LiftGeometry.preset("lift7_limited", image_size=128)
    g64 = LiftGeometry.preset("uniform", image_size=64, n_views=64, angle_range=(0, 180))
    assert g.view_angles().shape == (7,) and g.bin_centers().shape == (7, g.n_bins)
    assert g64.view_angles().shape == (64,)
    np.testing.assert_allclose(np.rad2deg(g64.view_angles()), np.arange(64) * 180 / 64)
    op = LiftOperator(g)
    x = torch.rand(2, 128, 128)
    y = op.A(x)
    z = op.A_adjoint(y)
    assert y.shape == (2, 7, g.n_bins) and z.shape == x.shape
    x_fbp = fbp(op, y)
    x_hat, info = fista(op, y, reg="tv", weight=0.01, max_iter=100)
    assert x_fbp.shape == x_hat.shape == x.shape
    assert info.objective.shape[0] == 2 and torch.isfinite(x_hat).all()
    op64 = LiftOperator(g64)
    assert op64.adjointness_error() < 1e-12
    assert op64.A(torch.rand(64, 64)).shape == (64, g64.n_bins)
