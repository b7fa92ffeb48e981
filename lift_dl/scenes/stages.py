"""The stages a scene is made of: each a function ``stage(ctx)`` that reads the artefacts it
``needs`` from ``ctx.data`` and stores those it ``makes``, composed from the existing homes
(:mod:`lift_dl.io`, :mod:`lift_dl.infer`, :mod:`lift_dl.recon`, :mod:`lift_dl.lightfield`,
:mod:`lift_dl.nlos`). Imports are inside the stages, so a stage that is off loads nothing.

Artefacts (shapes): ``capture`` (:class:`~lift_dl.io.Capture` or
:class:`~lift_dl.nlos.capture.NlosCapture`), ``rows`` (slice), ``image`` (T, L) corrected and
normalised streak rows, ``shear`` (float), ``sinograms`` (T, V, B) with ``layout``
(:class:`~lift_dl.io.CaptureLayout`, or :class:`FrameLayout` for a frames file), ``cube`` (path of a (T, N, N) ``.h5``), ``depth`` (path
of ``depth.h5``: depth, confidence, all_in_focus (T, N, N)), ``wall`` (G, G, T) unwarped wall
cube, ``hidden`` (path of ``hidden.h5``, (Z, Y, X)) with ``grid``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import numpy as np


@dataclass
class Context:
    """What a run carries between stages: its config, output folder and artefacts."""

    cfg: dict
    out: Path
    data: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Stage:
    """A stage: the artefacts it needs and makes; its function is the module's function of
    the same name (looked up when it runs)."""

    needs: tuple[str, ...]
    makes: tuple[str, ...]


def _image(ctx: Context) -> np.ndarray:
    """Corrected rows when ``distortion`` ran, else the normalised rows without correction."""
    if "image" not in ctx.data:
        ctx.data["image"] = ctx.data["capture"].corrected(distortion=False)[ctx.data["rows"]]
    return ctx.data["image"]


@dataclass(frozen=True)
class FrameLayout:
    """The layout of a frames file: its camera, every bin measured."""

    geometry: object
    measured: None = None


def frames_geometry(cfg: dict):
    """The camera of a frames input: ``geometry=`` (.yaml/.yml/.json) or the file's own attribute."""
    from ..infer.flow import file_geometry, read_geometry
    if cfg["geometry"] is not None:
        return read_geometry(cfg["geometry"], "geometry")
    own = file_geometry(cfg["input"])
    if own is None:
        raise ValueError(f"input {cfg['input']} is a frames file without a camera: give geometry=camera.yaml")
    return own


def load(ctx: Context) -> None:
    """input (+ calibration) -> capture, rows; a frames file -> sinograms (T, V, B) or lines
    (T, L), read lazily, and its layout."""
    from ..infer.flow import RowView, parse_rows
    cfg = ctx.cfg
    if Path(cfg["input"]).suffix.lower() != ".mat":
        from ..io import read_frames
        frames = read_frames(cfg["input"])
        ctx.data["rows"] = rows = parse_rows(cfg["rows"], frames.shape[0], "rows")
        ctx.data.update(sinograms=RowView(frames, rows), layout=FrameLayout(frames_geometry(cfg)))
        return
    if cfg["scene_name"] == "nlos":
        from ..nlos.capture import load_nlos_capture
        cap = load_nlos_capture(cfg["input"])
    else:
        from ..io import load_capture
        cap = load_capture(cfg["input"], cfg["calibration"])
    ctx.data["capture"] = cap
    ctx.data["rows"] = parse_rows(cfg["rows"], cap.streak.shape[0], "rows")


def distortion(ctx: Context) -> None:
    """capture -> image (T, L): streak_tform correction (transient captures), min-max normalisation."""
    ctx.data["image"] = ctx.data["capture"].corrected()[ctx.data["rows"]]


def refocus(ctx: Context) -> None:
    """image -> shear: the refocus shear whose views agree best (or ``refocus.shear``)."""
    fixed = ctx.cfg["refocus"]["shear"]
    if fixed is not None:
        ctx.data["shear"] = float(fixed)
        return
    from ..infer.focus import focus_shear
    shear, _ = focus_shear(_image(ctx), ctx.data["capture"].calibration)
    ctx.data["shear"] = float(shear)
    ctx.notes["shear"] = round(float(shear), 4)


def sinogram(ctx: Context) -> None:
    """image, shear -> sinograms (T, V, B), layout."""
    from ..io import CaptureLayout
    image = _image(ctx)
    shear = ctx.data.get("shear", ctx.cfg["refocus"]["shear"] or 0.0)
    lay = CaptureLayout(ctx.data["capture"].calibration, image.shape[1], shear=shear)
    ctx.data["layout"], ctx.data["sinograms"] = lay, lay.sinograms(image)


def _reconstructor_options(ctx: Context, transient: bool) -> dict:
    cfg, r = ctx.cfg, ctx.cfg["reconstruct"]
    options = dict(progress=bool(cfg["progress"]))
    if cfg["method"] == "fista":
        options.update(reg=None if r["reg"] == "none" else r["reg"], weight=float(r["weight"]),
                       iterations=int(r["iterations"] or (30 if transient else 50)))
    if cfg["method"] in ("onnx", "torch"):
        options["model"] = cfg["model_path"]
    return options


def reconstruct(ctx: Context) -> None:
    """sinograms, layout -> cube: DIR/cube.h5 (T, N, N), streamed chunk by chunk over time rows."""
    from ..infer import make_reconstructor
    from ..infer.flow import write_cube
    lay, sino = ctx.data["layout"], ctx.data["sinograms"]
    r = ctx.cfg["reconstruct"]
    rows = ctx.data["rows"]
    options = _reconstructor_options(ctx, rows.stop - rows.start > 1)
    rec = make_reconstructor(ctx.cfg["method"], lay.geometry, chunk=int(r["chunk"]), measured=lay.measured,
                             support=None if r["support"] == "none" else r["support"],
                             skip_dark=not r.get("all_frames", False), **options)
    path = ctx.out / "cube.h5"
    attrs = {"scene": ctx.cfg["scene_name"], "method": ctx.cfg["method"], "source": str(ctx.cfg["input"]),
             "rows": [rows.start, rows.stop], "shear": float(ctx.data.get("shear", 0.0))}
    stats = write_cube(rec, sino, path, attrs)
    del ctx.data["sinograms"]                      # the cube is on disk; the sinograms are done
    ctx.data["cube"] = path
    ctx.notes["reconstruct"] = stats.summary()


def deconvolve(ctx: Context) -> None:
    """cube -> DIR/cube_deconvolved.h5: Richardson-Lucy with the calibrated PSF (TD_PSF for
    transient captures, cropped as the authors do), chunk by chunk."""
    import torch
    from ..infer.flow import capture_psf, close
    from ..io import CubeWriter, read_frames
    from ..io.cube import read_metadata
    from ..recon.deconv import richardson_lucy
    psf = capture_psf(ctx.data["capture"], "the deconvolve stage (switch it off: stages.deconvolve=false)")
    src, path = ctx.data["cube"], ctx.out / "cube_deconvolved.h5"
    cube, chunk = read_frames(src), int(ctx.cfg["reconstruct"]["chunk"])
    geometry = ctx.data["layout"].geometry if "layout" in ctx.data else None
    meta = read_metadata(src)
    attrs = {k: v for k, v in meta.items() if isinstance(v, (str, int, float))}
    try:
        with CubeWriter(path, tuple(cube.shape), geometry, {**attrs, "deconvolve": "richardson-lucy"}) as writer:
            for start in range(0, cube.shape[0], chunk):
                x = torch.from_numpy(np.asarray(cube[start:start + chunk], dtype=np.float32))
                writer.write(richardson_lucy(x, psf, n_iter=int(ctx.cfg["deconvolve"]["iterations"])).numpy())
    finally:
        close(cube)
    ctx.data["cube"] = path


def depth(ctx: Context) -> None:
    """image -> DIR/depth.h5: focal stack over the calibration's depth range, denoising, focus
    measure, depth map and all-in-focus image per time bin (:func:`lift_dl.lightfield.depth.run_depth`,
    streamed ``depth.chunk`` frames at a time)."""
    from ..lightfield.calibration import calibration_shears
    from ..lightfield.depth import DepthOptions, run_depth
    from ..lightfield.refocus import capture_planes
    d, cap = ctx.cfg["depth"], ctx.data["capture"]
    image = _image(ctx)
    cal = calibration_shears(cap.calibration)
    shears = np.linspace(cal.min(), cal.max(), int(d["planes"]))
    options = _reconstructor_options(ctx, cap.transient)
    options.pop("progress")
    if d["iterations"] and ctx.cfg["method"] == "fista":
        options["iterations"] = int(d["iterations"])
    planes = capture_planes(ctx.cfg["method"], cap.calibration, image.shape[1], shears, support="disc", **options)
    opts = DepthOptions(measure=d["measure"], window=int(d["window"]), denoise=d["denoise"],
                        fusion=d["fusion"], min_confidence=float(d["min_confidence"]))
    rows = ctx.data["rows"]
    path = ctx.out / "depth.h5"
    summary = run_depth(planes, image, opts, path, keep_stack=bool(d["stack"]), chunk=int(d["chunk"]),
                        progress=bool(ctx.cfg["progress"]),
                        attrs={"source": str(ctx.cfg["input"]), "calibration": cap.calibration.source,
                               "rows": [rows.start, rows.stop], "method": ctx.cfg["method"],
                               "scene": ctx.cfg["scene_name"]})
    ctx.data["depth"] = path
    ctx.notes["depth_confident_fraction"] = round(summary["confident_fraction"], 4)


def wall(ctx: Context) -> None:
    """capture -> wall (G, G, T): distortion, sinograms, FISTA-TV per time bin, unwarp."""
    from ..nlos.capture import wall_cube
    rows, w = ctx.data["rows"], ctx.cfg["wall"]
    ctx.data["wall"] = wall_cube(ctx.data["capture"], method=ctx.cfg["method"], weight=float(w["weight"]),
                                 iterations=int(w["iterations"]), rows=(rows.start, rows.stop),
                                 progress=bool(ctx.cfg["progress"]))


def phasor(ctx: Context) -> None:
    """wall -> hidden volume (Z, Y, X): phasor field, written to DIR/hidden.h5."""
    from ..nlos.capture import reconstruct_capture
    from ..nlos.hidden import write_hidden
    p, cap, rows = ctx.cfg["phasor"], ctx.data["capture"], ctx.data["rows"]
    vol, grid, notes = reconstruct_capture(
        cap, cube=ctx.data.pop("wall"), method=p["method"], coherence=bool(p["coherence"]),
        voxel=float(p["voxel_mm"]) * 1e-3, shape=tuple(int(v) for v in p["shape"]), depth_start=p["depth_start"],
        wavelength_voxels=float(p["wavelength"]), cycles=float(p["cycles"]), progress=bool(ctx.cfg["progress"]))
    path = ctx.out / "hidden.h5"
    write_hidden(path, vol, grid, {"method": p["method"], "source": str(ctx.cfg["input"]),
                                   "rows": f"{rows.start}:{rows.stop}",
                                   **{k: v for k, v in notes.items() if isinstance(v, (int, float, str))}})
    ctx.data.update(hidden=path, grid=grid, volume=vol)


def pictures(ctx: Context) -> None:
    """PNGs of what ran: DIR/montage.png (frames, MIP, time of peak) of the cube, DIR/depth.png
    of the depth map, DIR/hidden.png of the hidden volume."""
    name = Path(ctx.cfg["input"]).stem
    made = []
    if "cube" in ctx.data:
        from ..infer.flow import cube_montage
        rows = ctx.data["rows"]
        made.append(cube_montage(ctx.data["cube"], ctx.out / "montage.png", rows,
                                 f"{name}: {ctx.cfg['method']}, rows {rows.start}:{rows.stop}"))
    if "depth" in ctx.data:
        from ..lightfield.pictures import save_depth_montage
        made.append(save_depth_montage(ctx.data["depth"], ctx.out / "depth.png"))
    if "hidden" in ctx.data:
        from ..nlos.hidden import save_hidden_png
        made.append(save_hidden_png(ctx.out / "hidden.png", ctx.data.pop("volume"), ctx.data["grid"],
                                    f"{name}: {ctx.cfg['phasor']['method']}"))
    ctx.notes["pictures"] = [Path(p).name for p in made]


#: every stage a scene can declare; a scene's config lists the ones it can run, in order
STAGES: dict[str, Stage] = {
    "load": Stage((), ("capture", "rows")),
    "distortion": Stage(("capture",), ("image",)),
    "refocus": Stage(("capture",), ("shear",)),
    "sinogram": Stage(("capture",), ("sinograms", "layout")),
    "reconstruct": Stage(("sinograms", "layout"), ("cube",)),
    "deconvolve": Stage(("cube",), ("cube",)),
    "depth": Stage(("capture",), ("depth",)),
    "wall": Stage(("capture",), ("wall",)),
    "phasor": Stage(("wall",), ("hidden", "grid")),
    "pictures": Stage((), ()),
}
