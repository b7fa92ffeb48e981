"""Training losses: supervised MSE, and measurement-only (no ground truth) training.

The measurement-only loss (Equivariant Imaging, Chen, Tachella & Davies, ICCV 2021;
its noise-robust form, CVPR 2022) is, for a reconstruction ``x1 = f(y1)``,

    mc_weight * |g (A x1 - y2)|^2  +  ei_weight * |f(A T x1 + n) - T x1|^2
        [+ poisson_weight * NLL]  [+ tv_weight * level * mean |grad x1|]

with ``g`` the model's fixed data scale (``A 1`` has mean ``1/g``; ``mc_metric="data"``) and ``T`` a random
rotation and shift of each frame, kept inside the inscribed disc the lenslets see
(``support="disc"``). The measurements alone cannot see the missing wedge; the second
term asks the model to reconstruct rotated copies of its own output, whose wedge lies
elsewhere. ``rotation="any"`` draws a uniform angle; ``"quarter"`` +-90 deg plus an offset
up to ``angle_spread``, which carries a wedge centred 90 deg from the views' cone onto the
cone; ``mirror`` adds left-right reflections; ``ei_transforms`` copies of every frame get
their own transform per step. The optional TV term (``level`` the frame's mean ``g y``) is a
hand-made prior like FISTA-TV's, on the same intensity scale as the others. With
``ei_spectrum="seen"`` the EI error counts only at the frequencies of ``T x1`` that come from
the views' cone of ``x1`` (the rest is ``x1``'s own guess of its missing wedge, rotated);
``"wedge"`` only at those of them in the missing wedge of the output, which the measurement
``A T x1`` does not hold (the views' cone is then the data term's alone).
With ``ei_noise`` the measurement of ``T x1`` gets a fresh draw ``n`` of the run's noise, as
real data would. With ``ei_detach`` ``T x1`` is a fixed target (no gradient
through it): the term then teaches the model the pseudo-pairs (A T x1 + n, T x1) and cannot be
lowered by making ``x1`` smoother, easier to reconstruct, at the cost of the data fit.
With ``mc_metric="image"`` the data term is the error of the regularised back-projection of the
residual instead, ``|A^T (A A^T + eps)^-1 (A x1 - y2)|^2`` per pixel (:func:`image_metric`, ``eps``
= ``mc_eps`` times the mean eigenvalue of ``A A^T``): as ``eps -> 0`` the image-space error of
``x1`` in the part of the image the views determine (the row space of ``A``), the error the
PSNR counts, where the plain data term weighs the low frequencies the views repeat most.
With ``ema`` > 0 (mean teacher, Tarvainen & Valpola 2017) the EI target is ``T f_ema(y1)``
instead, from a copy of the model whose weights follow the live ones as an exponential moving
average (:func:`make_teacher`, :func:`ema_update`): a target that is an average of the recent
models, with less of the live model's step-to-step noise. The teacher gets no gradient.

Noise (``noise_aware="r2r"``, Recorrupted-to-Recorrupted, Pang et al. CVPR 2021): the
model sees ``y1 = y + sqrt(a / (1 - a)) z`` and the data term compares with
``y2 = y - sqrt((1 - a) / a) z``, ``z`` Gaussian with the data's own (shot + read) noise
variance, so the two noises are uncorrelated and the data term's expectation is the
error against the noise-free ``A x`` (plus a constant): the model is not asked to fit
the noise. ``noise_aware="none"`` is ``y1 = y2 = y``. The optional Poisson term is the
negative log-likelihood of the photon counts ``K y / mean(y)`` given ``K A x1 / mean(y)``,
per photon.
"""
from __future__ import annotations

import copy
import math
from typing import Any, Mapping

import torch
from torch import nn

from ..data.noise import NoiseModel
from ..geometry import disc_support
from ..operator import LiftOperator
from .evaluation import missing_wedge, transformed_wedge

LOSSES = ("supervised", "measurement_only")
#: The options and their plain defaults (configs/trainer/default.yaml sets the recommended ones).
#: ``lr_scale`` is the training loop's (the learning rate of measurement-only training is the
#: optimiser's times it: :func:`~lift_dl.train.loop.phase_learning_rate`), checked here with the rest.
OPTIONS = {"mc_weight": 1.0, "ei_weight": 1.0, "poisson_weight": 0.0, "max_shift": 8, "ei_noise": True,
           "noise_aware": "none", "r2r_alpha": 0.15, "ei_detach": False, "support": "none",
           "rotation": "any", "angle_spread": 45.0, "mirror": False, "ei_transforms": 1,
           "tv_weight": 0.0, "ei_spectrum": "all", "lr_scale": 1.0, "ema": 0.0, "mc_metric": "data",
           "mc_eps": 0.01}
NOISE_AWARE = ("none", "r2r")
SUPPORTS = ("none", "disc")
ROTATIONS = ("any", "quarter")
EI_SPECTRA = ("all", "seen", "wedge")
MC_METRICS = ("data", "image")


def random_transform(x: torch.Tensor, generator: torch.Generator, max_shift: float,
                     support: torch.Tensor | None = None, rotation: str = "any", spread_deg: float = 45.0,
                     mirror: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``(T x, theta)``: each frame of ``x`` (M, N, N) rotated about the centre and shifted by up
    to ``max_shift`` pixels in x and y (bilinear, zeros outside), then multiplied by ``support``
    (N, N) when given, and the maps ``theta`` (M, 2, 3) float64 of ``affine_grid``. Differentiable
    in ``x``.

    ``rotation="any"``: a uniform angle in [0, 360) deg; ``"quarter"``: +-90 deg plus a uniform
    offset in [-spread_deg, spread_deg], the rotations that carry a missing wedge centred 90 deg
    from the views' cone onto the cone (and the cone onto the wedge). ``mirror``: half the frames
    are also mirrored left-right first (a reflection maps the cone and the wedge onto themselves).
    """
    m, n = x.shape[0], x.shape[-1]
    angle = torch.rand(m, generator=generator, dtype=torch.float64) * (2 * math.pi)
    shift = (torch.rand(m, 2, generator=generator, dtype=torch.float64) * 2 - 1) * (2 * max_shift / n)
    if rotation == "quarter":   # the uniform draw above decides the sign, a second one the offset
        offset = (torch.rand(m, generator=generator, dtype=torch.float64) * 2 - 1) * math.radians(spread_deg)
        angle = torch.where(angle < math.pi, 0.5 * math.pi, -0.5 * math.pi) + offset
    cos, sin = torch.cos(angle), torch.sin(angle)
    flip = torch.ones(m, dtype=torch.float64)
    if mirror:
        flip = torch.where(torch.rand(m, generator=generator, dtype=torch.float64) < 0.5, -1.0, 1.0)
    theta = torch.stack([torch.stack([cos * flip, -sin, shift[:, 0]], -1),
                         torch.stack([sin * flip, cos, shift[:, 1]], -1)], 1)
    grid = nn.functional.affine_grid(theta.to(x.dtype).to(x.device), (m, 1, n, n), align_corners=False)
    out = nn.functional.grid_sample(x[:, None], grid, mode="bilinear", padding_mode="zeros",
                                    align_corners=False)[:, 0]
    return (out if support is None else out * support), theta


def differences(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward differences of ``x`` (..., N, N) along rows and columns, each (..., N, N) (the
    last one along its axis 0, Neumann, as :func:`lift_dl.recon.regularizers.gradient`), out of
    place: differentiable."""
    return (nn.functional.pad(torch.diff(x, dim=-2), (0, 0, 0, 1)),
            nn.functional.pad(torch.diff(x, dim=-1), (0, 1)))


def tv_penalty(x: torch.Tensor, level: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """Mean over frames of ``level_i * mean |grad x_i|`` (isotropic TV, forward differences,
    smoothed by ``eps * level_i`` so it is differentiable at flat regions), for ``x`` (M, N, N)
    and the frames' intensity ``level`` (M,): degree 2 in the intensity, like the other terms,
    so its weight does not depend on the data's units (as FISTA-TV's weight relative to the
    data scale)."""
    lv = level.clamp_min(1e-12)[:, None, None]
    dr, dc = differences(x)
    mag = (dr * dr + dc * dc + (eps * lv) ** 2).sqrt() - eps * lv
    return (lv[:, 0, 0] * mag.flatten(1).mean(1)).mean()


def _check_weight(value: Any, name: str, positive: bool = False) -> None:
    """Raises a ValueError naming ``name`` unless ``value`` is a finite number >= 0 (> 0 when
    ``positive``); booleans are refused."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and (value > 0 if positive else value >= 0)):
        raise ValueError(f"{name} must be a finite number {'>' if positive else '>='} 0, got {value!r}")


def _check_options(opts: Mapping[str, Any]) -> None:
    unknown = sorted(set(opts) - set(OPTIONS))
    if unknown:
        raise ValueError(f"unknown measurement-only option(s) {unknown}; known: {list(OPTIONS)}")
    for k in ("mc_weight", "ei_weight", "poisson_weight", "tv_weight", "max_shift"):
        _check_weight(opts[k], f"trainer.measurement.{k}")
    for k in ("lr_scale", "mc_eps"):
        _check_weight(opts[k], f"trainer.measurement.{k}", positive=True)
    if isinstance(opts["ema"], bool) or not (isinstance(opts["ema"], (int, float)) and 0 <= opts["ema"] < 1):
        raise ValueError(f"trainer.measurement.ema must be a number in [0, 1) (0: no teacher), got {opts['ema']!r}")
    if not (isinstance(opts["r2r_alpha"], (int, float)) and 0 < opts["r2r_alpha"] < 1):
        raise ValueError(f"trainer.measurement.r2r_alpha must be in (0, 1), got {opts['r2r_alpha']!r}")
    if not (isinstance(opts["angle_spread"], (int, float)) and 0 <= opts["angle_spread"] <= 90):
        raise ValueError(f"trainer.measurement.angle_spread must be in [0, 90] deg, got {opts['angle_spread']!r}")
    if isinstance(opts["ei_transforms"], bool) or not isinstance(opts["ei_transforms"], int) or opts["ei_transforms"] < 1:
        raise ValueError(f"trainer.measurement.ei_transforms must be an integer >= 1, got {opts['ei_transforms']!r}")
    if not isinstance(opts["mirror"], bool):
        raise ValueError(f"trainer.measurement.mirror must be true or false, got {opts['mirror']!r}")
    for k, known in (("noise_aware", NOISE_AWARE), ("support", SUPPORTS), ("rotation", ROTATIONS),
                     ("ei_spectrum", EI_SPECTRA), ("mc_metric", MC_METRICS)):
        if opts[k] not in known:
            raise ValueError(f"trainer.measurement.{k} must be one of {known}, got {opts[k]!r}")


def image_metric(op: LiftOperator, eps_rel: float) -> torch.Tensor:
    """``L`` (K, K) float64, K = views x bins, with ``|r L|^2 = |A^T (A A^T + eps)^-1 r|^2`` for a
    residual ``r`` (..., K), ``eps = eps_rel * mean eigenvalue of A A^T``: ``L = U diag(sqrt(l) /
    (l + eps))`` from the eigenvectors ``U`` and eigenvalues ``l`` of ``A A^T``."""
    m = op.matrix
    lam, u = torch.linalg.eigh(torch.from_numpy((m @ m.T).toarray()).double())
    lam = lam.clamp_min(0)
    return u * (lam.sqrt() / (lam + eps_rel * float(lam.mean())))


def row_space_error(r: torch.Tensor, metric: torch.Tensor, image_size: int) -> torch.Tensor:
    """Per frame (M,), the mean squared error per image pixel of the regularised back-projection
    ``A^T (A A^T + eps)^-1 r`` of the residual ``r`` (M, V, B), ``metric`` from :func:`image_metric`:
    for ``r = A d`` (eps -> 0) the mean square of the part of ``d`` in the row space of ``A``."""
    return (r.flatten(1) @ metric.to(r)).pow(2).sum(1) / (image_size * image_size)


def make_teacher(model: nn.Module) -> nn.Module:
    """The mean teacher of ``model``: a copy without gradients whose batch norms normalise by
    the batch as the live model's do in training, but leave their running statistics alone
    (momentum 0; :func:`ema_update` sets them)."""
    teacher = copy.deepcopy(model).requires_grad_(False)
    for m in teacher.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.momentum = 0.0
    return teacher


@torch.no_grad()
def ema_update(teacher: nn.Module, model: nn.Module, decay: float, step: int) -> None:
    """After optimiser step ``step`` (0-based): every floating parameter and buffer of
    ``teacher`` becomes ``d * teacher + (1 - d) * model`` with ``d = min(decay, 1 - 1 / (step + 1))``
    (the first step copies the model, and early teachers average over all the steps so far);
    integer buffers (batch counts) are copied."""
    d = min(float(decay), 1.0 - 1.0 / (step + 1))
    live = model.state_dict()
    for name, t in teacher.state_dict().items():
        if t.is_floating_point():
            t.mul_(d).add_(live[name].detach(), alpha=1.0 - d)
        else:
            t.copy_(live[name])


class MeasurementOnlyLoss:
    """``loss(net, y, teacher=None) -> (loss, parts)`` from measurements ``y`` (M, V, B) only
    (see module doc); ``teacher``: the mean teacher (:func:`make_teacher`) that makes the EI
    target when ``ema`` > 0.

    Args:
        op: the camera's operator (exact sparse A, differentiable).
        noise: the noise model used for ``ei_noise``, the photon level of the Poisson term and
            the noise variance of ``r2r``.
        options: any of :data:`OPTIONS`.
        seed: seed of the transforms and noise draws.
        photons_per_unit: for data of a fixed absolute scale (a capture's frames): photons per
            unit of ``y``, so the shot-noise variance is ``y / photons_per_unit`` (plus the
            noise model's read noise in photons); None: ``noise.photons`` mean photons per bin
            of every frame, as the synthetic data are made.
    """

    def __init__(self, op: LiftOperator, noise: NoiseModel, options: Mapping[str, Any] | None = None,
                 seed: int = 0, photons_per_unit: float | None = None):
        opts = {**OPTIONS, **dict(options or {})}
        _check_options(opts)
        if opts["poisson_weight"] > 0 and noise.noiseless:
            raise ValueError("trainer.measurement.poisson_weight > 0 needs a photon level (noise is noiseless)")
        if photons_per_unit is not None and not (math.isfinite(photons_per_unit) and photons_per_unit > 0):
            raise ValueError(f"photons_per_unit must be a finite number > 0, got {photons_per_unit!r}")
        self.op, self.noise, self.opts, self.photons_per_unit = op, noise, opts, photons_per_unit
        n = op.geometry.image_size
        ones = torch.ones(n, n, dtype=torch.float64)
        self.data_scale = float(1.0 / op.A(ones).mean())
        self.support = torch.from_numpy(disc_support(n)) if opts["support"] == "disc" else None
        self.mc_map = image_metric(op, float(opts["mc_eps"])) if opts["mc_metric"] == "image" else None
        self.generator = torch.Generator().manual_seed(int(seed))

    def variance(self, y: torch.Tensor) -> torch.Tensor:
        """The noise variance of every element of ``y`` (M, V, B): shot noise at the data's level
        plus read noise and background, in the units of ``y``."""
        nz = self.noise
        if self.photons_per_unit is not None:
            unit = torch.full((y.shape[0], 1, 1), float(self.photons_per_unit), dtype=y.dtype, device=y.device)
        else:   # y = counts / unit, unit = K / mean(clean); a photon range: its geometric mean
            k = nz.photons if not isinstance(nz.photons, tuple) else math.sqrt(nz.photons[0] * nz.photons[1])
            unit = k / y.detach().mean(dim=(-2, -1), keepdim=True).clamp_min(1e-12)
        dark = nz.read_noise ** 2 + nz.background + nz.offset / 2
        return (y.detach().clamp_min(0) * unit + dark) / unit ** 2

    def recorrupt(self, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(model input, data-term target) from ``y``: ``(y, y)``, or the R2R pair whose noises
        are uncorrelated (``noise_aware="r2r"``, see module doc)."""
        if self.opts["noise_aware"] == "none" or (self.noise.noiseless and self.photons_per_unit is None):
            return y, y                  # noiseless data: the plain data term is already noise-free
        a = float(self.opts["r2r_alpha"])
        z = torch.randn(y.shape, generator=self.generator, dtype=torch.float64).to(y) * self.variance(y).sqrt()
        return y + math.sqrt(a / (1 - a)) * z, y - math.sqrt((1 - a) / a) * z

    def data_error(self, ax: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The data term of ``A x`` against ``y`` (M, V, B): the mean squared error of ``g A x``
        against ``g y`` (``mc_metric="data"``), or per image pixel, that of the regularised
        back-projection of ``A x - y`` (``"image"``, :func:`image_metric`)."""
        if self.mc_map is None:
            return nn.functional.mse_loss(ax * self.data_scale, y * self.data_scale)
        return row_space_error(ax - y, self.mc_map, self.op.geometry.image_size).mean()

    def ei_error(self, pred: torch.Tensor, target: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """The equivariance error of ``pred`` against ``target = T x1`` (M, N, N), ``theta`` the maps
        of ``T``: the mean squared error (``ei_spectrum="all"``), or its part at the frequencies of
        ``T x1`` that come from the views' cone of ``x1`` (``"seen"``; Parseval: the same sum over
        the other frequencies), so the target's own unmeasured wedge, rotated, is no target;
        ``"wedge"``: of these only the ones in the missing wedge."""
        if self.opts["ei_spectrum"] == "all":
            return nn.functional.mse_loss(pred, target)
        seen = ~transformed_wedge(self.op.geometry, theta)
        if self.opts["ei_spectrum"] == "wedge":
            wedge = missing_wedge(self.op.geometry)
            seen = seen & (wedge if wedge is not None else torch.zeros_like(seen[0]))
        seen = seen.to(pred.device)
        err = torch.fft.fft2(pred - target, norm="ortho")
        return (err.real.pow(2) + err.imag.pow(2))[seen].sum() / pred.numel()

    def __call__(self, net: nn.Module, y: torch.Tensor,
                 teacher: nn.Module | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        o, g = self.opts, self.data_scale
        if (teacher is not None) != (o["ema"] > 0):
            raise ValueError("trainer.measurement.ema > 0 needs a teacher network and ema = 0 takes none")
        y_in, y_target = self.recorrupt(y)
        x1 = net(y_in)
        ax1 = self.op.A(x1)
        parts = {"mc": self.data_error(ax1, y_target)}
        if o["ei_weight"] > 0:
            if teacher is not None:
                with torch.no_grad():
                    source = teacher(y_in)
            else:
                source = x1.detach() if o["ei_detach"] else x1
            x2, theta = random_transform(source.repeat(o["ei_transforms"], 1, 1),
                                         self.generator, float(o["max_shift"]),
                                         None if self.support is None else self.support.to(x1), o["rotation"],
                                         float(o["angle_spread"]), o["mirror"])
            y2 = self.op.A(x2)
            if o["ei_noise"] and not self.noise.noiseless:
                y2 = y2 + (self.noise.apply(y2.detach().cpu().double(), self.generator).to(y2) - y2.detach())
            parts["ei"] = self.ei_error(net(y2), x2, theta)
        if o["poisson_weight"] > 0:
            k = self.noise.photon_levels(y.shape[0], self.generator).to(y)[:, None, None]
            unit = k / y.mean(dim=(-2, -1), keepdim=True).clamp_min(1e-12)
            rate = (ax1 * unit).clamp_min(1e-6)
            counts = (y * unit).clamp_min(0)
            parts["poisson"] = (rate - counts * torch.log(rate)).mean() / k.mean()
        if o["tv_weight"] > 0:
            parts["tv"] = tv_penalty(x1, (y * g).detach().mean(dim=(-2, -1)).abs())
        total = sum(o[f"{k}_weight"] * v for k, v in parts.items())
        return total, {k: float(v.detach()) for k, v in parts.items()}


#: name -> (the power p of the per-pixel error, per-frame dB or not)
IMAGE_LOSSES = {"mse": (2, False), "frame_db": (2, True), "l1": (1, False), "frame_db_l1": (1, True)}


def check_supervised_options(mc_weight: Any, image_loss: Any, edge_weight: Any, mc_metric: Any = "data",
                             mc_eps: Any = 0.01) -> None:
    """Raises a ValueError naming the bad ``trainer.*`` option of the supervised loss."""
    for name, w in (("mc_weight", mc_weight), ("edge_weight", edge_weight)):
        _check_weight(w, f"trainer.{name}")
    _check_weight(mc_eps, "trainer.mc_eps", positive=True)
    if image_loss not in IMAGE_LOSSES:
        raise ValueError(f"trainer.image_loss must be one of {tuple(IMAGE_LOSSES)}, got {image_loss!r}")
    if mc_metric not in MC_METRICS:
        raise ValueError(f"trainer.mc_metric must be one of {MC_METRICS}, got {mc_metric!r}")
    if mc_metric == "image" and IMAGE_LOSSES[image_loss][0] != 2:
        raise ValueError(f"trainer.mc_metric=image is a squared image error: it needs trainer.image_loss mse or "
                         f"frame_db, got {image_loss!r}")


class SupervisedLoss:
    """``loss(pred, x)`` from the per-frame error, with ``d = pred - x`` and p = 2 (``mse``,
    ``frame_db``) or 1 (``l1``, ``frame_db_l1``),

        e_i = mean |d|^p + mc_weight * mean |g A d|^p + edge_weight * mean (|D_r d|^p + |D_c d|^p)

    The second term is the error as the camera sees it (``g`` as above, so the terms are on
    the image's scale): it weighs what the data determine, so the model's output explains
    its measurement (a low data residual on real captures) instead of trading it for the
    image prior. It compares with the clean ``A x``, not the noisy data: it never asks the
    model to fit noise or offsets (``mc_weight=0``: no operator call). With
    ``mc_metric="image"`` (p = 2 only) it is instead the mean square per pixel of the part of
    ``d`` in the row space of ``A``, ``|A^T (A A^T + eps)^-1 A d|^2`` (:func:`row_space_error`,
    ``eps = mc_eps`` x the mean eigenvalue of ``A A^T``, as the measurement-only data term): an
    image error like the first term, so ``e_i = |d_null|^2 + (1 + mc_weight) |d_row|^2``
    (eps -> 0), an error the views determine costing ``1 + mc_weight`` times one they cannot see,
    where ``data`` weighs the low frequencies the views repeat most. The third, the
    gradient-difference (edge) term (Mathieu et al., ICLR 2016), compares the forward
    differences ``D`` of the two images (:func:`differences`): with p = 2 it weighs the error's
    spectrum by ``1 + edge_weight * 4 (sin^2(pi k_r) + sin^2(pi k_c))``, up to 9 x at the Nyquist
    corner for weight 1, so fine detail and edges count more; with p = 1 it is the anisotropic
    TV of the error, which prefers a few sharp edge errors to many small smooth ones.

    ``mse`` / ``l1`` average ``e_i`` over the batch, so bright, dense frames dominate;
    ``frame_db`` / ``frame_db_l1`` average ``(20 / p) log10(e_i + floor^(p/2))`` over the frames:
    for ``frame_db`` with no extra terms minus the mean per-frame PSNR the held-out split is
    scored by (:func:`~lift_dl.train.evaluation.score`), every frame counting by its relative
    error, a sparse pulse as much as a garment. ``floor`` (1e-6: 60 dB) bounds the weight of
    frames that are already almost exact (blank ones).

    Shape: pred, x ``(M, N, N)``.
    """

    def __init__(self, op: LiftOperator, mc_weight: float = 0.0, image_loss: str = "mse", floor: float = 1e-6,
                 edge_weight: float = 0.0, mc_metric: str = "data", mc_eps: float = 0.01):
        check_supervised_options(mc_weight, image_loss, edge_weight, mc_metric, mc_eps)
        if not (isinstance(floor, (int, float)) and math.isfinite(floor) and floor > 0):
            raise ValueError(f"the frame_db floor must be a finite number > 0, got {floor!r}")
        self.op, self.mc_weight, self.edge_weight = op, float(mc_weight), float(edge_weight)
        self.image_loss, self.floor = image_loss, float(floor)
        self.power, self.db = IMAGE_LOSSES[image_loss]
        ones = torch.ones(op.geometry.image_size, op.geometry.image_size, dtype=torch.float64)
        self.data_scale = float(1.0 / op.A(ones).mean())
        self.mc_map = image_metric(op, float(mc_eps)) if mc_metric == "image" and self.mc_weight > 0 else None

    def __call__(self, pred: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        p = self.power
        d = pred - x

        def mean_p(t: torch.Tensor) -> torch.Tensor:
            return (t.pow(2) if p == 2 else t.abs()).flatten(1).mean(1)

        err = mean_p(d)                                                  # (M,)
        if self.mc_weight > 0:
            ad = self.op.A(d)
            seen = mean_p(ad * self.data_scale) if self.mc_map is None else row_space_error(
                ad, self.mc_map, self.op.geometry.image_size)
            err = err + self.mc_weight * seen
        if self.edge_weight > 0:
            dr, dc = differences(d)
            err = err + self.edge_weight * (mean_p(dr) + mean_p(dc))
        if self.db:
            return (20.0 / p) * torch.log10(err + self.floor ** (p / 2)).mean()
        return err.mean()
