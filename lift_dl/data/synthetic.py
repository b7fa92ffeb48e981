"""Fresh synthetic training pairs on the fly (no file).

:class:`SyntheticPairs` is a map-style torch Dataset: item i is rendered from
generators seeded by ``(seed, epoch, i)`` only, so DataLoader workers agree, runs
repeat, and ``shuffle=True`` is free. ``__getitems__`` renders a whole batch in one
vectorised call (the DataLoader uses it automatically), so pairs come much faster
than a U-net consumes them. Call ``set_epoch(e)`` between epochs to draw new pairs
(with ``persistent_workers=False`` the workers see the new epoch).

``scene_reuse=k`` measures every scene k times: items ``k s ... k s + k - 1`` show scene s
(seeded by ``(seed, epoch, s)``), the first as drawn, the others under distinct random
dihedral transforms (90-degree rotations and flips of the image, :func:`dihedral`), each
measured with its own noise. A batch renders each scene it holds once, so keep the copies
together (``ResumableSampler(..., block=k)``); the scenes, not A, are most of a batch's cost.
``scene_transforms="family"`` draws a copy's transform only among those that keep the scene one
of its family (the source's :meth:`~lift_dl.data.source_base.ImageSource.symmetries`: all 8 for the
transient families, the left-right mirror for garments, none for digits); a copy left without one
is a freshly drawn scene of the same family (seeded by ``(seed, epoch, item)``), so the mix's shares
stay as drawn. ``"all"`` (the default) transforms every scene.

Example::

    ds = SyntheticPairs(geometry, "mix", NoiseModel(photons=100), length=30000, seed=0)
    loader = DataLoader(ds, batch_size=16, shuffle=True, num_workers=2)
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ..geometry import LiftGeometry
from ..operator import LiftOperator
from ..recon.deconv import blur
from .noise import NoiseModel
from .sources import ImageSource, make_source


class SyntheticPairs(Dataset):
    """(measurement (V, B) float32, image (N, N) float32) pairs made on demand.

    Args:
        geometry: the camera.
        source: an ImageSource, a source name, or ``{name: ..., <options>}``.
        noise: a NoiseModel, ``{photons, read_noise, background}``, or None (noiseless).
        length: number of items per epoch.
        seed: base seed.
        with_labels: items are (measurement, image, label).
        psf: a 2D PSF (h, w) that blurs each scene before it is measured while the image
            stays sharp (a model trained on such pairs outputs the deconvolved image), or None.
        scene_reuse: k in 1..8, pairs per scene (see module doc); ``length`` must be a multiple.
        scene_transforms: ``"all"`` (any of the 8 dihedral transforms) or ``"family"`` (only those
            that keep a scene in its family, see module doc); used when ``scene_reuse`` > 1.
    """

    SCENE_TRANSFORMS = ("all", "family")

    def __init__(self, geometry: LiftGeometry, source: ImageSource | str | dict[str, Any],
                 noise: NoiseModel | dict | None = None, length: int = 10000, seed: int = 0,
                 with_labels: bool = False, psf=None, scene_reuse: int = 1, scene_transforms: str = "all"):
        if not isinstance(geometry, LiftGeometry):
            raise TypeError(f"geometry must be a LiftGeometry, got {type(geometry).__name__}")
        if isinstance(source, str):
            source = make_source(source, geometry.image_size)
        elif isinstance(source, dict) or hasattr(source, "keys"):
            opts = dict(source)
            source = make_source(opts.pop("name"), geometry.image_size, **opts)
        if not isinstance(source, ImageSource):
            raise TypeError(f"source must be an ImageSource, name or dict, got {type(source).__name__}")
        if source.image_size != geometry.image_size:
            raise ValueError(f"source makes {source.image_size} x {source.image_size} images, the camera "
                             f"has N={geometry.image_size}")
        self.noise = noise if isinstance(noise, NoiseModel) else NoiseModel.from_dict(noise)
        if isinstance(length, bool) or int(length) != length or length < 1:
            raise ValueError(f"length must be a positive integer, got {length!r}")
        if isinstance(seed, bool) or int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        check_scene_reuse(scene_reuse, length, scene_transforms)
        self.geometry, self.source, self.length, self.seed = geometry, source, int(length), int(seed)
        self.scene_reuse, self.scene_transforms = int(scene_reuse), scene_transforms
        self.with_labels, self.epoch = bool(with_labels), 0
        self.psf = None if psf is None else torch.as_tensor(np.asarray(psf, dtype=np.float32))
        self._op: LiftOperator | None = None

    @property
    def op(self) -> LiftOperator:
        """The operator, built on first use in each process (not pickled to workers)."""
        if self._op is None:
            self._op = LiftOperator(self.geometry)
        return self._op

    def set_epoch(self, epoch: int) -> None:
        """Items of another epoch are other pairs."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.length

    def batch(self, indices: Sequence[int]) -> tuple[torch.Tensor, ...]:
        """Stacked (measurements (b, V, B), images (b, N, N)[, labels (b,)]) for these items."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            raise ValueError("batch needs at least one index")
        if idx.min() < -self.length or idx.max() >= self.length:
            raise IndexError(f"index out of range for {self.length} items")
        idx = np.where(idx < 0, idx + self.length, idx)
        seqs = [np.random.SeedSequence([self.seed, self.epoch, int(i)]) for i in idx]
        if self.scene_reuse == 1:
            images, labels = self.source.sample_each([np.random.default_rng(s.spawn(1)[0]) for s in seqs])
        else:   # each scene once, then every item's copy of it
            scenes, where = np.unique(idx // self.scene_reuse, return_inverse=True)
            scene_seqs = [np.random.SeedSequence([self.seed, self.epoch, int(s)]).spawn(2) for s in scenes]
            images, labels = self.source.sample_each([np.random.default_rng(c[0]) for c in scene_seqs])
            allowed = self.source.symmetries(labels) if self.scene_transforms == "family" else [None] * len(scenes)
            order = [self.transforms(c[1], a) for c, a in zip(scene_seqs, allowed)]
            copy = np.array([order[w][i % self.scene_reuse] for w, i in zip(where, idx)])
            images = np.stack([dihedral(images[w], max(d, 0)) for w, d in zip(where, copy)])
            labels = labels[where]
            fresh = np.flatnonzero(copy < 0)   # no transform left in the family: a new scene of it
            if fresh.size:
                images[fresh], labels[fresh] = self.source.sample_like(labels[fresh], [np.random.default_rng(
                    np.random.SeedSequence([self.seed, self.epoch, int(idx[j])], spawn_key=(2,))) for j in fresh])
        images = self.geometry.visible(images)
        x = torch.from_numpy(np.ascontiguousarray(images))
        with torch.no_grad():
            clean = self.op.A(x if self.psf is None else blur(x, self.psf))
            if self.noise.noiseless:
                meas = clean
            else:   # one noise stream per item, so item i never depends on its batch mates
                meas = self.noise.apply_each(clean, [torch.Generator().manual_seed(
                    int(s.generate_state(1, np.uint64)[0])) for s in seqs])
        out = (meas, x)
        return out + (torch.from_numpy(labels),) if self.with_labels else out

    def transforms(self, seq: np.random.SeedSequence, allowed: np.ndarray | None = None) -> np.ndarray:
        """(scene_reuse,) the dihedral transform of each copy of a scene: 0 (as drawn), then
        distinct others drawn from ``seq``, only among ``allowed`` ((8,) bool; None: all), and -1
        for the copies left when those run out (each a freshly drawn scene)."""
        others = np.random.default_rng(seq).permutation(np.arange(1, 8))
        if allowed is not None:
            others = others[allowed[others]]
        out = np.concatenate([[0], others[:self.scene_reuse - 1]])
        return np.concatenate([out, np.full(self.scene_reuse - out.size, -1)]).astype(np.int64)

    def __getitem__(self, i: int):
        return tuple(t[0] for t in self.batch([i]))

    def __getitems__(self, indices: Sequence[int]) -> list[tuple[torch.Tensor, ...]]:
        return list(zip(*self.batch(indices)))

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_op"] = None
        return state


def check_scene_reuse(reuse, length: int, transforms, prefix: str = "", length_name: str = "length") -> None:
    """Clear errors for ``scene_reuse`` (1..8, dividing ``length``) and ``scene_transforms``; ``prefix``
    and ``length_name`` name them as the caller's user knows them (``data.``, ``data.n_train``)."""
    if isinstance(reuse, bool) or not isinstance(reuse, (int, np.integer)) or not 1 <= reuse <= 8:
        raise ValueError(f"{prefix}scene_reuse must be an integer in 1..8 (the 8 dihedral transforms), got {reuse!r}")
    if length % reuse:
        raise ValueError(f"{length_name}={length} must be a multiple of {prefix}scene_reuse={reuse}")
    if transforms not in SyntheticPairs.SCENE_TRANSFORMS:
        raise ValueError(f"{prefix}scene_transforms must be one of {SyntheticPairs.SCENE_TRANSFORMS} (a scene's copies "
                         f"under any dihedral transform, or only those that keep it in its family), got {transforms!r}")


def dihedral(image: np.ndarray, d: int) -> np.ndarray:
    """``image`` (..., N, N) under dihedral transform d in 0..7: rotated by 90 * (d % 4)
    degrees, then transposed when d >= 4 (0: unchanged, 5: mirrored left-right, 7: upside down)."""
    out = np.rot90(image, int(d) % 4, axes=(-2, -1))
    return np.swapaxes(out, -1, -2) if d >= 4 else out
