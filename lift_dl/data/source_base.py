"""The base of every image source (:class:`ImageSource`: ``draw`` then ``render``) and its
checks, apart from :mod:`lift_dl.data.sources` so the sources defined elsewhere
(:mod:`~lift_dl.data.monitor`, :mod:`~lift_dl.data.transient`) build on it without an import cycle."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

SPLITS = ("train", "val", "test")


def _check_n(n) -> int:
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"number of samples must be a positive integer, got {n!r}")
    return int(n)


def _range(value, name: str, lo: float = 0.0) -> tuple[float, float]:
    a, b = (float(v) for v in (value if isinstance(value, Sequence) else (value, value)))
    if not (np.isfinite(a) and np.isfinite(b) and lo <= a <= b):
        raise ValueError(f"{name} must be a range (lo, hi) with {lo} <= lo <= hi, got {value!r}")
    return a, b


def _shares(weights, families: Sequence[str], source: str) -> np.ndarray:
    """``{family: weight}`` -> the families' shares (n_families,), summing to 1 (missing ones 0)."""
    w = dict(weights)
    unknown = sorted(set(w) - set(families))
    if unknown:
        raise ValueError(f"unknown {source} famil(ies) {unknown}; known: {list(families)}")
    p = np.array([float(w.get(f, 0.0)) for f in families])
    if not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
        raise ValueError(f"{source} weights must be finite, >= 0 and not all 0, got {w}")
    return p / p.sum()


def concat_params(items: list[dict]) -> dict:
    """Join ``draw`` results (dicts of arrays with a leading sample axis)."""
    return {k: np.concatenate([p[k] for p in items]) for k in items[0]}


class ImageSource:
    """Base class: ``draw`` random parameters, ``render`` them to images.

    Args:
        image_size: N, the frame is N x N.
    """

    name = "source"
    class_names: tuple[str, ...] = ("image",)
    in_family: tuple[int, ...] = (0,)   # dihedral transforms that keep a sample a scene of this source

    def __init__(self, image_size: int):
        if isinstance(image_size, bool) or int(image_size) != image_size or image_size < 8:
            raise ValueError(f"image_size must be an integer >= 8, got {image_size!r}")
        self.image_size = int(image_size)
        self.options: dict[str, Any] = {}

    @property
    def n_classes(self) -> int:
        return len(self.class_names)

    def draw(self, n: int, rng: np.random.Generator) -> dict:
        raise NotImplementedError

    def render(self, params: dict) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n images (n, N, N) float32 in [0, 1] and labels (n,) int64."""
        n = _check_n(n)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return self.render(self.draw(n, rng))

    def sample_each(self, rngs: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        """One sample per generator, rendered as one batch."""
        _check_n(len(rngs))
        return self.render(concat_params([self.draw(1, r) for r in rngs]))

    def symmetries(self, labels: np.ndarray) -> np.ndarray:
        """(n, 8) bool: the dihedral transforms (:func:`~lift_dl.data.synthetic.dihedral`, 0 the
        identity) that map each sample, known by its label, to a scene its family could have drawn.
        A source names its own in ``in_family``; the base trusts the identity alone."""
        out = np.zeros((len(labels), 8), bool)
        out[:, list(self.in_family)] = True
        return out

    def sample_like(self, labels: np.ndarray, rngs: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        """One fresh sample per generator, each from the family of its label (a mix: the label's
        component); a single-family source: :meth:`sample_each`."""
        return self.sample_each(rngs)

    def for_split(self, split: str) -> "ImageSource":
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; known: {SPLITS}")
        return self

    def describe(self) -> dict:
        """JSON-able description (name and options), stored in dataset files."""
        return {"name": self.name, **self.options}

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in self.options.items())
        return f"{type(self).__name__}(image_size={self.image_size}{', ' if opts else ''}{opts})"
