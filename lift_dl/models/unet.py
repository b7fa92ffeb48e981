"""U-net with conv-BN-ReLU blocks, skip connections and a residual output."""
from __future__ import annotations

from functools import lru_cache

import torch
from torch import nn

from .adjoint import nonzero


@lru_cache(maxsize=16)
def _phase(f: int, lo: int, height: int, width: int) -> torch.Tensor:
    """(height, width) int64: the sub-pixel ``((r + lo) % f) * f + (c + lo) % f`` of each pixel."""
    r, c = torch.arange(lo, lo + height), torch.arange(lo, lo + width)
    return (r % f)[:, None] * f + (c % f)[None, :]


def _block(c_in: int, c_out: int, first: int = 3) -> nn.Sequential:
    """Two conv - batch norm - ReLU layers, the first ``first`` x ``first`` (odd), the second 3x3."""
    layers = []
    for c, k in ((c_in, first), (c_out, 3)):
        layers += [nn.Conv2d(c, c_out, k, padding=k // 2, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class UNet(nn.Module):
    """U-net (Ronneberger et al.) with ``depth`` 2x down/up-sampling stages.

    Args:
        depth: number of pooling stages (>= 1); H and W must be divisible by ``2**depth``.
        base_width: channels of the first stage; stage k has ``base_width * 2**k``.
        in_channels, out_channels: image channels.
        residual: add the input to the output (``in_channels == out_channels``).
        downscale: run the stages at 1/downscale resolution: the input is folded into
            ``downscale**2`` times the channels (pixel unshuffle) and unfolded at the end
            (pixel shuffle). 4 makes a 128 x 128 network about 5x cheaper.
        stem_kernel: kernel side of the very first convolution (odd; 3 as every other, or 1:
            a per-pixel mix of the input channels, much cheaper where they are many, e.g. a
            focal stack's planes times ``downscale**2``).
        head_kernel: kernel side of the last convolution (odd; 1, or 3: with ``downscale`` > 1
            each output pixel then reads the features of its block and the 8 around it).

    Shape:
        (B, in_channels, H, W) -> (B, out_channels, H, W); H and W must be divisible by
        :attr:`multiple`.
    """

    def __init__(self, depth: int = 3, base_width: int = 16, in_channels: int = 1,
                 out_channels: int = 1, residual: bool = True, downscale: int = 1, stem_kernel: int = 3,
                 head_kernel: int = 1):
        super().__init__()
        for name, v in (("depth", depth), ("base_width", base_width), ("in_channels", in_channels),
                        ("out_channels", out_channels), ("downscale", downscale), ("stem_kernel", stem_kernel),
                        ("head_kernel", head_kernel)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"UNet {name} must be a positive integer, got {v!r}")
        for name, v in (("stem_kernel", stem_kernel), ("head_kernel", head_kernel)):
            if v % 2 == 0:
                raise ValueError(f"UNet {name} must be odd, got {v}")
        if residual and in_channels != out_channels:
            raise ValueError(f"a residual UNet needs in_channels == out_channels, got {in_channels} and {out_channels}")
        self.depth, self.base_width, self.residual = int(depth), int(base_width), bool(residual)
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.downscale, self.stem_kernel, self.head_kernel = int(downscale), int(stem_kernel), int(head_kernel)
        widths = [self.base_width * 2 ** k for k in range(self.depth + 1)]
        self.down = nn.ModuleList([_block(self.in_channels * self.downscale ** 2, widths[0], self.stem_kernel)] +
                                  [_block(widths[k], widths[k + 1]) for k in range(self.depth)])
        self.pool = nn.MaxPool2d(2)
        self.upsample = nn.ModuleList([nn.ConvTranspose2d(widths[k + 1], widths[k], 2, stride=2)
                                       for k in reversed(range(self.depth))])
        self.up = nn.ModuleList([_block(2 * widths[k], widths[k]) for k in reversed(range(self.depth))])
        self.head = nn.Conv2d(widths[0], self.out_channels * self.downscale ** 2, self.head_kernel,
                              padding=self.head_kernel // 2)

    @property
    def multiple(self) -> int:
        """H and W must be multiples of this."""
        return self.downscale * 2 ** self.depth

    def check_size(self, height: int, width: int) -> None:
        if height % self.multiple or width % self.multiple:
            raise ValueError(f"UNet of depth {self.depth} and downscale {self.downscale} needs H and W divisible "
                             f"by {self.multiple}, got {height} x {width}; change model.unet or the image size")

    def _trunk(self, h: torch.Tensor) -> torch.Tensor:
        """The U-net after its first block: ``h`` is that block's output, (B, base_width, h, w);
        returns the last up block's output, (B, base_width, h, w), before the head."""
        skips = [h]
        for block in self.down[1:]:
            skips.append(block(self.pool(skips[-1])))
        h = skips.pop()
        for upsample, block in zip(self.upsample, self.up):
            h = block(torch.cat([skips.pop(), upsample(h)], dim=1))
        return h

    def forward(self, x: torch.Tensor, folded: bool = False, unfold: bool = True) -> torch.Tensor:
        """``folded=True``: ``x`` is already pixel-unshuffled, (B, in_channels * downscale**2,
        H/downscale, W/downscale); the output is (B, out_channels, H, W) either way (the
        residual is added before the pixel shuffle, the same sum), or, with ``unfold=False``,
        stays pixel-unshuffled (B, out_channels * downscale**2, H/downscale, W/downscale)."""
        f = self.downscale
        channels = self.in_channels * (f * f if folded else 1)
        if x.dim() != 4 or x.shape[1] != channels:
            raise ValueError(f"UNet expects (B, {channels}, H, W), got {tuple(x.shape)}")
        self.check_size(int(x.shape[-2]) * (f if folded else 1), int(x.shape[-1]) * (f if folded else 1))
        if f > 1 and not folded:
            return self.forward(nn.functional.pixel_unshuffle(x, f), folded=True, unfold=unfold)
        out = self.head(self._trunk(self.down[0](x)))
        out = x + out if self.residual else out
        return nn.functional.pixel_shuffle(out, f) if folded and f > 1 and unfold else out

    def forward_padded(self, x: torch.Tensor, lo: int, hi: int, scale: torch.Tensor | None = None) -> torch.Tensor:
        """The same as ``forward`` on ``x`` zero-padded by ``lo`` (top, left) and ``hi`` (bottom,
        right) pixels, cropped back, without the padded, pixel-unshuffled copies: the padding and
        the unshuffle go into the first convolution (a ``kf x kf`` kernel at stride ``f``, f =
        downscale, the k x k (``stem_kernel``) kernel's taps rearranged) and the crop and the pixel shuffle into
        the head (a stride-``f`` transposed convolution, the 1 x 1 head's weights rearranged, or after
        a k x k ``head_kernel`` one with one-hot weights; the bias a periodic image). Equal up to float
        rounding; no weights change. The form a padded DANN exports: onnxruntime runs it 8 % faster
        per frame, eager torch 16-22 % slower than the padded copy (docs/capture.md).

        ``scale`` (B, 1, 1, 1) >= 0: ``scale * forward_padded(x / scale)`` (``x / 1`` where the
        scale is 0) without a full-size division or product: the first convolution is linear and
        bias-free, so its (``f * f`` times smaller) output is divided instead; the head's input is
        multiplied, its bias rides along as one more input channel equal to the scale, and the
        residual adds ``x`` itself.

        Shape: (B, in_channels, H, W) -> (B, out_channels, H, W), H + lo + hi and W + lo + hi
        divisible by :attr:`multiple`."""
        f, c_in, c_out = self.downscale, self.in_channels, self.out_channels
        if x.dim() != 4 or x.shape[1] != c_in:
            raise ValueError(f"UNet expects (B, {c_in}, H, W), got {tuple(x.shape)}")
        h_in, w_in = int(x.shape[-2]), int(x.shape[-1])
        self.check_size(h_in + lo + hi, w_in + lo + hi)
        first = self.down[0][0]
        o, k = first.weight.shape[0], self.stem_kernel
        # unshuffled channel c*f*f + a*f + b at tap (di, dj) reads pixel (f*(i + di - k//2) + a, f*(j + dj - k//2) + b)
        stem = first.weight.reshape(o, c_in, f, f, k, k).permute(0, 1, 4, 2, 5, 3).reshape(o, c_in, k * f, k * f)
        p_lo, p_hi = (k // 2) * f + lo, (k // 2) * f + hi
        if p_lo == p_hi:
            h = nn.functional.conv2d(x, stem, stride=f, padding=p_lo)
        else:
            h = nn.functional.conv2d(nn.functional.pad(x, (p_lo, p_hi, p_lo, p_hi)), stem, stride=f)
        if scale is not None:
            h = h / nonzero(scale)
        h = self._trunk(self.down[0][1:](h))
        # head channel c*f*f + a*f + b at (i, j) is pixel (f*i + a, f*j + b) of output channel c
        if self.head_kernel > 1:
            # a k x k head stays a convolution at 1/f resolution (as one k*f x k*f transposed convolution
            # onnxruntime ran it 1.3x slower per frame), then a one-hot stride-f transposed convolution shuffles
            h = nn.functional.conv2d(h, self.head.weight, padding=self.head_kernel // 2)
            head = torch.eye(c_out * f * f, dtype=h.dtype, device=h.device).reshape(-1, c_out, f, f)
        else:
            head = self.head.weight[:, :, 0, 0].t().reshape(-1, c_out, f, f)
        if scale is not None:      # s * (head(h) + bias) = head'([s h, s]): the bias as the weights of a channel s
            h = torch.cat([h * scale, scale.expand(-1, 1, *h.shape[-2:])], 1)
            head = torch.cat([head, self.head.bias.reshape(1, c_out, f, f)])
        crop = min(lo, hi)
        out = nn.functional.conv_transpose2d(h, head, stride=f, padding=crop)
        if lo != hi:
            a, b = lo - crop, hi - crop
            out = out[..., a:out.shape[-2] - b, a:out.shape[-1] - b]
        if scale is None:
            # bias of output pixel (r, c): head channel ((r + lo) % f) * f + (c + lo) % f (a constant gather on export)
            out = out + self.head.bias.reshape(c_out, f * f)[:, _phase(f, lo, h_in, w_in).to(x.device)]
        return x + out if self.residual else out

    def extra_repr(self) -> str:
        return (f"depth={self.depth}, base_width={self.base_width}, residual={self.residual}, "
                f"downscale={self.downscale}, stem_kernel={self.stem_kernel}, head_kernel={self.head_kernel}")
