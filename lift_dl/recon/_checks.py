"""Input checks shared by the reconstructions: shapes, dtypes, finite values."""
from __future__ import annotations

import torch


#: Computed in float32: the sparse products and FFTs have no half-precision kernels on CPU.
LOW_PRECISION = (torch.float16, torch.bfloat16)


def as_float_tensor(x, name: str) -> torch.Tensor:
    """A float32/float64 tensor of ``x``: ints, numpy arrays, float16 and bfloat16 become
    float32; complex input is refused (a LIFT measurement is real)."""
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
    if x.is_complex():
        raise ValueError(f"{name} is complex ({x.dtype}); LIFT images and measurements are real: "
                         "pass x.real or x.abs() as you mean it")
    if not x.is_floating_point() or x.dtype in LOW_PRECISION:
        x = x.float()
    return x


def check_tail(x: torch.Tensor, tail: tuple[int, ...], name: str) -> None:
    if x.dim() < len(tail) or tuple(x.shape[x.dim() - len(tail):]) != tuple(tail):
        raise ValueError(f"{name} must end in shape {tuple(tail)}, got {tuple(x.shape)}")


def check_finite(x: torch.Tensor, n_tail: int, name: str) -> None:
    """Raise ValueError naming the first frame (index over the leading dims) that
    holds a NaN or Inf. ``n_tail`` trailing dims make up one frame."""
    bad = ~torch.isfinite(x)
    if not bool(bad.any()):
        return
    lead = x.shape[:x.dim() - n_tail]
    if not lead:
        raise ValueError(f"{name} contains NaN or Inf (frame 0 of an unbatched input)")
    per_frame = bad.reshape(*lead, -1).any(-1)
    first = tuple(int(i) for i in per_frame.nonzero()[0])
    where = str(first[0]) if len(first) == 1 else str(first)
    raise ValueError(f"{name} frame {where} contains NaN or Inf "
                     f"({int(per_frame.sum())} of {per_frame.numel()} frames affected, "
                     f"leading dims {tuple(lead)})")
