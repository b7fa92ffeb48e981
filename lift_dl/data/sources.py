"""Image sources: where the training and evaluation scenes come from.

Every source has ``sample(n, rng) -> (images, labels)`` with images float32 (n, N, N)
in [0, 1] and labels int64 (n,), and is built by :func:`make_source`:

==================  ============================================================
``mnist_style``     synthetic handwritten digits (:mod:`lift_dl.data.digits`)
``fashion_style``   synthetic FashionMNIST-like garments (:mod:`lift_dl.data.garments`)
``mnist``           real MNIST from the raw IDX files under ``root`` (torchvision)
``fashion_mnist``   real FashionMNIST, likewise
``mix``             weighted mix of other sources; labels offset per component
``shepp_logan``     scikit-image's Shepp-Logan phantom (evaluation image)
``cameraman``       scikit-image's cameraman photograph (evaluation image)
``captured``        displayed images of a monitor capture (:mod:`lift_dl.data.monitor`)
``transient``       light-in-flight-like frames: fibres, pulses, spots (:mod:`lift_dl.data.transient`)
``nlos_wall``       instantaneous relay-wall images of hidden scenes (:mod:`lift_dl.data.nlos_wall`)
``general``         a broad procedural mix for generalisation (:mod:`lift_dl.data.general`)
==================  ============================================================

The 28 x 28 sources (digits, garments, MNIST, FashionMNIST) are shown in the N x N
frame the way a monitor shows them to the camera: the 28-pixel canvas spans a
random fraction ``display_scale`` of the frame (bilinear upscaling), shifted by up
to ``display_shift * N`` pixels; outside it the frame is dark.

Sampling is split into ``draw(n, rng)`` (every random number, in a fixed order) and
``render(params)``: ``sample`` is ``render(draw(n, rng))`` and ``sample_each(rngs)``
draws one sample from each generator and renders them together, which is how
:class:`~lift_dl.data.synthetic.SyntheticPairs` makes sample i depend on i alone.
``for_split(split)`` returns the source to use for a train/val/test split: the real
datasets keep their images apart (train: the train file minus a held-out tail;
val: that tail; test: the t10k file); synthetic sources return themselves.
"""
from __future__ import annotations

import inspect
import os
from functools import lru_cache

import numpy as np
import torch

from . import digits, garments
from .render import display
from .source_base import SPLITS, ImageSource, _check_n, _range, _shares, concat_params


class CanvasSource(ImageSource):
    """A 28 x 28 canvas source shown on a monitor (see module doc).

    Args:
        image_size: N.
        display_scale: (lo, hi) fraction of N the canvas spans.
        display_shift: largest shift of the canvas centre, as a fraction of N.
    """

    canvas_size = 28

    def __init__(self, image_size: int, display_scale=(0.75, 1.0), display_shift: float = 0.05):
        super().__init__(image_size)
        self.display_scale = _range(display_scale, "display_scale", lo=1e-3)
        if not (np.isfinite(display_shift) and 0 <= display_shift <= 0.5):
            raise ValueError(f"display_shift must be in [0, 0.5], got {display_shift!r}")
        self.display_shift = float(display_shift)
        self.options = {"display_scale": list(self.display_scale), "display_shift": self.display_shift}

    def draw_canvas(self, n: int, rng: np.random.Generator) -> dict:
        raise NotImplementedError

    def canvas(self, params: dict) -> torch.Tensor:
        """(n, 28, 28) canvases in [0, 1]."""
        raise NotImplementedError

    def draw(self, n: int, rng: np.random.Generator) -> dict:
        p = self.draw_canvas(n, rng)
        p["display_frac"] = rng.uniform(*self.display_scale, n)
        p["display_shift"] = rng.uniform(-self.display_shift, self.display_shift, (n, 2))
        return p

    def render(self, params: dict) -> tuple[np.ndarray, np.ndarray]:
        N = self.image_size
        frac = torch.from_numpy(params["display_frac"]).float()
        offset = (N * (1 - frac[:, None]) / 2 + N * torch.from_numpy(params["display_shift"]).float())
        img = display(self.canvas(params), N, frac * N / self.canvas_size, offset)
        return img.clamp_(0, 1).numpy(), params["labels"].astype(np.int64)


class DigitSource(CanvasSource):
    """Synthetic handwritten digits (``mnist_style``), see :mod:`lift_dl.data.digits`.

    Args:
        width: pen sigma range, canvas pixels. slant: max shear. rotation: max angle, deg.
        jitter: control-point jitter (fraction of the glyph box). Others: :class:`CanvasSource`.
    """

    name = "mnist_style"
    class_names = digits.CLASS_NAMES   # in_family: the identity alone (no digit is drawn mirrored or turned)

    def __init__(self, image_size: int, width=(0.6, 1.25), slant: float = 0.35, rotation: float = 12.0,
                 jitter: float = 0.05, **display_kw):
        super().__init__(image_size, **display_kw)
        self.width = _range(width, "width", lo=0.2)
        for k, v in (("slant", slant), ("rotation", rotation), ("jitter", jitter)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
        self.slant, self.rotation, self.jitter = float(slant), float(rotation), float(jitter)
        self.options.update(width=list(self.width), slant=self.slant, rotation=self.rotation, jitter=self.jitter)

    def draw_canvas(self, n, rng):
        return digits.draw_digits(n, rng, self.width, self.slant, self.rotation, self.jitter)

    def canvas(self, params):
        return digits.render_digits(params)


class GarmentSource(CanvasSource):
    """Synthetic FashionMNIST-like garments (``fashion_style``), see :mod:`lift_dl.data.garments`."""

    name = "fashion_style"
    class_names = garments.CLASS_NAMES
    in_family = (0, 5)   # and the left-right mirror: outlines are symmetric, shoes and bags drawn facing both ways

    def draw_canvas(self, n, rng):
        return garments.draw_garments(n, rng)

    def canvas(self, params):
        return garments.render_garments(params)


_IDX_FILES = ("train-images-idx3-ubyte", "train-labels-idx1-ubyte",
              "t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte")


@lru_cache(maxsize=8)
def _load_idx(kind: str, root: str, train: bool, download: bool) -> tuple[torch.Tensor, torch.Tensor]:
    from torchvision import datasets
    cls = {"mnist": datasets.MNIST, "fashion_mnist": datasets.FashionMNIST}[kind]
    try:
        ds = cls(root, train=train, download=download)
    except Exception as e:   # torchvision raises RuntimeError / ValueError on bad files
        raise ValueError(f"could not read the {kind} IDX files under {root}: {e}") from e
    return ds.data, ds.targets


class IDXSource(CanvasSource):
    """Real MNIST / FashionMNIST from the standard raw IDX files (via torchvision).

    Args:
        image_size: N.
        root: folder holding ``MNIST/raw/`` or ``FashionMNIST/raw/`` (torchvision layout).
        split: ``train`` (train file minus the held-out tail), ``val`` (the tail, a
            ``val_fraction`` of the train file) or ``test`` (the t10k file).
        download: fetch the files if missing (only when asked).
    """

    def __init__(self, image_size: int, name: str = "mnist", root: str = "data", split: str = "train",
                 download: bool = False, val_fraction: float = 5000 / 60000, **display_kw):
        super().__init__(image_size, **display_kw)
        if name not in ("mnist", "fashion_mnist"):
            raise ValueError(f"IDXSource name must be 'mnist' or 'fashion_mnist', got {name!r}")
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; known: {SPLITS}")
        if not 0 <= val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
        self.name, self.root, self.split = name, os.fspath(root), split
        self.download, self.val_fraction = bool(download), float(val_fraction)
        self.class_names = digits.CLASS_NAMES if name == "mnist" else garments.CLASS_NAMES
        folder = os.path.join(self.root, "MNIST" if name == "mnist" else "FashionMNIST", "raw")
        missing = [os.path.join(folder, f) for f in _IDX_FILES if not os.path.isfile(os.path.join(folder, f))]
        if missing and not self.download:
            raise FileNotFoundError(
                f"{name}: raw IDX files not found; expected " + ", ".join(missing)
                + " (put the uncompressed files there, or set download=true to fetch them)")
        self.options.update(root=self.root, split=split, download=self.download, val_fraction=self.val_fraction)

    def _pool(self) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
        data, targets = _load_idx(self.name, self.root, self.split != "test", self.download)
        n = data.shape[0]
        n_val = int(round(n * self.val_fraction)) if self.split != "test" else 0
        idx = {"train": np.arange(n - n_val), "val": np.arange(n - n_val, n), "test": np.arange(n)}[self.split]
        if idx.size == 0:
            raise ValueError(f"{self.name} split {self.split!r} is empty ({n} images, val_fraction "
                             f"{self.val_fraction})")
        return data, targets, idx

    def symmetries(self, labels):
        """Real FashionMNIST: the left-right mirror too, but for the shoes (all face left); MNIST: the identity."""
        out = super().symmetries(labels)
        if self.name == "fashion_mnist":
            out[:, 5] = ~np.isin(labels, (5, 7, 9))
        return out

    def for_split(self, split):
        super().for_split(split)
        opts = {k: v for k, v in self.options.items() if k != "split"}
        return IDXSource(self.image_size, name=self.name, split=split, **opts)

    def draw_canvas(self, n, rng):
        _, _, idx = self._pool()
        return {"index": rng.choice(idx, n, replace=n > idx.size)}

    def canvas(self, params):
        data, targets, _ = self._pool()
        i = torch.from_numpy(params["index"])
        params["labels"] = targets[i].numpy().astype(np.int64)
        return data[i].float() / 255.0


class StaticSource(ImageSource):
    """One fixed evaluation image (``shepp_logan`` or ``cameraman`` from scikit-image),
    resized to N x N with anti-aliasing; every sample is that image, label 0."""

    def __init__(self, image_size: int, name: str = "shepp_logan"):
        super().__init__(image_size)
        import skimage.data
        from skimage.transform import resize
        loaders = {"shepp_logan": lambda: skimage.data.shepp_logan_phantom(),
                   "cameraman": lambda: skimage.data.camera() / 255.0}
        if name not in loaders:
            raise ValueError(f"StaticSource name must be one of {sorted(loaders)}, got {name!r}")
        self.name, self.class_names = name, (name,)
        img = resize(loaders[name](), (self.image_size, self.image_size), order=1, anti_aliasing=True)
        self.image = np.clip(img, 0, 1).astype(np.float32)

    def draw(self, n, rng):
        return {"labels": np.zeros(n, np.int64)}

    def render(self, params):
        n = len(params["labels"])
        return np.repeat(self.image[None], n, 0), params["labels"]


class MixSource(ImageSource):
    """Weighted mix of sources; sample i comes from component k with probability
    ``weights[k]``. Labels of component k are offset by the class counts of the
    components before it (e.g. mnist_style 0-9, fashion_style 10-19).

    Args:
        image_size: N.
        components: ``{name: weight}``, or a list of ``{name: ..., weight: ..., <options>}``.
    """

    name = "mix"

    def __init__(self, image_size: int, components=None, _built: list | None = None):
        super().__init__(image_size)
        if _built is None:
            if components is None:
                components = {"mnist_style": 0.5, "fashion_style": 0.5}
            specs = ([{"name": k, "weight": v} for k, v in dict(components).items()]
                     if hasattr(components, "keys") else [dict(c) for c in components])
            if not specs:
                raise ValueError("mix needs at least one component")
            _built = []
            for spec in specs:
                if "name" not in spec or "weight" not in spec:
                    raise ValueError(f"mix component needs 'name' and 'weight', got {spec}")
                name, w = spec.pop("name"), float(spec.pop("weight"))
                if name == "mix":
                    raise ValueError("a mix cannot contain a mix")
                _built.append((make_source(name, image_size, **spec), w))
        w = np.array([w for _, w in _built], dtype=np.float64)
        if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"mix weights must be finite, >= 0 and not all 0, got {w.tolist()}")
        self.components = [s for s, _ in _built]
        self.weights = w / w.sum()
        self.offsets = np.cumsum([0] + [s.n_classes for s in self.components])[:-1]
        self.class_names = tuple(f"{s.name}:{c}" for s in self.components for c in s.class_names)
        self.options = {"components": [{**s.describe(), "weight": float(x)}
                                       for s, x in zip(self.components, self.weights)]}

    def for_split(self, split):
        super().for_split(split)
        return MixSource(self.image_size, _built=[(s.for_split(split), w)
                                                   for s, w in zip(self.components, self.weights)])

    def draw(self, n, rng):
        comp = rng.choice(len(self.components), n, p=self.weights)
        parts = [s.draw(int((comp == k).sum()), rng) if (comp == k).any() else None
                 for k, s in enumerate(self.components)]
        return {"component": comp, "parts": parts}

    def render(self, params):
        comp = params["component"]
        images = np.empty((len(comp), self.image_size, self.image_size), np.float32)
        labels = np.empty(len(comp), np.int64)
        for k, (s, part) in enumerate(zip(self.components, params["parts"])):
            if part is not None:
                sel = comp == k
                images[sel], lab = s.render(part)
                labels[sel] = lab + self.offsets[k]
        return images, labels

    def family_of(self, labels: np.ndarray) -> np.ndarray:
        """Component index of each label (of :class:`GeneralSource`: its family in ``general.FAMILIES``)."""
        return np.searchsorted(self.offsets, np.asarray(labels), side="right") - 1

    def symmetries(self, labels):
        labels = np.asarray(labels)
        comp, out = self.family_of(labels), np.zeros((len(labels), 8), bool)
        for k, s in enumerate(self.components):
            sel = comp == k
            if sel.any():
                out[sel] = s.symmetries(labels[sel] - self.offsets[k])
        return out

    def sample_like(self, labels, rngs):
        labels = np.asarray(labels)
        return self._by_component(self.family_of(labels), rngs,
                                  lambda k, s, sel: s.sample_like(labels[sel] - self.offsets[k], [rngs[i] for i in sel]))

    def sample_each(self, rngs):
        comp = np.array([r.choice(len(self.components), p=self.weights) for r in rngs])
        return self._by_component(comp, rngs, lambda k, s, sel: s.sample_each([rngs[i] for i in sel]))

    def _by_component(self, comp: np.ndarray, rngs, sample) -> tuple[np.ndarray, np.ndarray]:
        """Images (n, N, N) and labels (n,) of n = len(rngs) samples, component ``comp[i]`` for sample i:
        ``sample(k, source_k, indices)`` gives those of component k (labels in the component's own range)."""
        _check_n(len(rngs))
        images = np.empty((len(rngs), self.image_size, self.image_size), np.float32)
        labels = np.empty(len(rngs), np.int64)
        for k, s in enumerate(self.components):
            sel = np.flatnonzero(comp == k)
            if sel.size:
                images[sel], lab = sample(k, s, sel)
                labels[sel] = lab + self.offsets[k]
        return images, labels


class GeneralSource(MixSource):
    """The ``general`` source: the weighted families of :mod:`lift_dl.data.general`, then a
    random look per frame (:class:`~lift_dl.data.general.Look`).

    Args:
        image_size: N.
        weights: ``{family: weight}`` over ``general.FAMILIES`` (missing families weigh 0).
        contrast: (lo, hi) peak value of a frame, log-uniform.
        background: (lo, hi) background level under the support (fraction of the peak).
        background_p: probability of a background.
        full_frame: probability that the support is the whole frame (else a disc of radius
            0.3-0.75 N around a point near the centre).
        invert: probability of an inverted frame (dark scene on a bright background).

    Shape:
        ``sample(n, rng)`` -> images (n, N, N) float32 in [0, 1], labels (n,) int64.
    """

    name = "general"

    def __init__(self, image_size: int, weights=None, contrast=(0.35, 1.0), background=(0.0, 0.4),
                 background_p: float = 0.4, full_frame: float = 0.4, invert: float = 0.1):
        from .general import DEFAULT_WEIGHTS, FAMILIES, Look, procedural_families
        p = _shares(DEFAULT_WEIGHTS if weights is None else weights, FAMILIES, "general")
        self.look = Look(image_size, contrast, background, background_p, full_frame, invert)
        fams = {**procedural_families(int(image_size)), "digits": DigitSource(image_size),
                "garments": GarmentSource(image_size)}
        super().__init__(image_size, _built=[(fams[f], w) for f, w in zip(FAMILIES, p)])
        self.families = fams
        self.class_names = tuple(f"{f}:{c}" for f in FAMILIES for c in fams[f].class_names)
        self.options = {"weights": {f: float(x) for f, x in zip(FAMILIES, p)}, **self.look.describe()}

    def for_split(self, split):
        ImageSource.for_split(self, split)       # every family is synthetic: one source for all splits
        return self

    def draw(self, n, rng):
        return {**super().draw(n, rng), "look": self.look.draw(n, rng)}

    def render(self, params):
        images, labels = super().render(params)
        return self.look.apply(images, params["look"]), labels

    def sample_each(self, rngs):
        return self._with_look(*super().sample_each(rngs), rngs)

    def sample_like(self, labels, rngs):
        return self._with_look(*super().sample_like(labels, rngs), rngs)

    def _with_look(self, images, labels, rngs):
        """The samples under a look per frame, each drawn from its own generator."""
        return self.look.apply(images, concat_params([self.look.draw(1, r) for r in rngs])), labels


def _registry() -> dict[str, tuple[type, dict]]:
    from .monitor import CapturedSource   # imported here: torch-free until a source is built
    from .nlos_wall import NlosWallSource
    from .transient import TransientSource
    return {
        "mnist_style": (DigitSource, {}),
        "fashion_style": (GarmentSource, {}),
        "mnist": (IDXSource, {"name": "mnist"}),
        "fashion_mnist": (IDXSource, {"name": "fashion_mnist"}),
        "mix": (MixSource, {}),
        "shepp_logan": (StaticSource, {"name": "shepp_logan"}),
        "cameraman": (StaticSource, {"name": "cameraman"}),
        "captured": (CapturedSource, {}),
        "transient": (TransientSource, {}),
        "nlos_wall": (NlosWallSource, {}),
        "general": (GeneralSource, {}),
    }


SOURCE_NAMES = ("mnist_style", "fashion_style", "mnist", "fashion_mnist", "mix",
                "shepp_logan", "cameraman", "captured", "transient", "nlos_wall", "general")


def _options(cls: type, fixed: dict) -> set[str]:
    """Keyword options a source class takes (its __init__ and its bases')."""
    out: set[str] = set()
    for c in inspect.getmro(cls):
        if "__init__" in vars(c) and c is not object:
            out |= {k for k, p in inspect.signature(c.__init__).parameters.items()
                    if p.kind is p.POSITIONAL_OR_KEYWORD and not k.startswith("_")}
    return out - {"self", "image_size"} - set(fixed)


def make_source(name: str, image_size: int, **kw) -> ImageSource:
    """Build an image source by name (see the module table); ``kw`` are its options."""
    if name not in SOURCE_NAMES:
        raise ValueError(f"unknown image source {name!r}; known: {list(SOURCE_NAMES)}")
    cls, fixed = _registry()[name]
    allowed = _options(cls, fixed)
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise ValueError(f"source {name!r} got unknown option(s) {unknown}; it accepts {sorted(allowed)}")
    return cls(image_size, **fixed, **kw)
