"""Compose a scene's config, check it against the input, plan it, run only its stages that are
on, and record what ran in ``DIR/run.json``.

``run.json``: ``{"scene", "why", "stages": [{"name", "ran", "seconds", "peak_mb", "added_mb"}...], "inputs":
[{"path", "bytes", "sha256"}], "config", "version", "outputs", "notes"}``; ``peak_mb`` is the
process's peak resident memory during the stage (Linux ``VmHWM``, reset before each stage),
``added_mb`` that peak less the resident memory when the stage started.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from ..configs import CONFIGS, compose_config
from . import stages as st

SCENE_DIR = CONFIGS / "scene"


def scene_names() -> list[str]:
    """The scenes of ``configs/scene`` (``auto`` included)."""
    return sorted(p.stem for p in SCENE_DIR.glob("*.yaml"))


def declared_stages(scene: str) -> list[str]:
    """The stages a scene can run, in order, as its own config file lists them."""
    from omegaconf import OmegaConf
    return list(OmegaConf.load(SCENE_DIR / f"{scene}.yaml").get("stages", {}))


def _scene_override(overrides: list[str]) -> str:
    picks = [o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0].lstrip("+") == "scene"]
    return picks[-1] if picks else "auto"


def compose(overrides: list[str]) -> dict:
    """The run config for ``lift run OVERRIDES`` as a plain dict (``+stages.X=`` may add or replace)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue
    scene = _scene_override(overrides)
    if scene not in scene_names():
        raise ValueError(f"unknown scene {scene!r}; known: {', '.join(scene_names())}")
    # a stage switch may add or replace (check_scene names the stages a scene cannot run)
    overrides = ["++" + o.lstrip("+") if o.lstrip("+").startswith("stages.") else o for o in overrides]
    cfg = compose_config("run", overrides)
    for key in ("input", "output"):
        try:
            getattr(cfg, key)
        except MissingMandatoryValue:
            raise ValueError(f"lift run needs {key}=...") from None
    cfg = OmegaConf.to_container(cfg, resolve=True)
    if cfg["rows"] is not None:
        cfg["rows"] = str(cfg["rows"])            # rows=450 reaches Hydra as an int
    return cfg


# ------------------------------------------------------------------ the input
#: stages that need a calibrated capture: a frames file brings sinograms (or lines) and a geometry
CAPTURE_STAGES = ("distortion", "refocus", "sinogram", "deconvolve", "depth")


def inspect_input(path: str | Path) -> dict:
    """What the input is, from its headers (and a capture's calibration fields) only:
    ``{"rows", "pixels", "nlos": bool, "own_calibration": bool, "frames": shape or None}``."""
    import scipy.io
    from ..io.cube import CUBE_SUFFIXES
    from ..nlos.capture import NLOS_FIELDS
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"input {path} does not exist")
    if path.suffix.lower() in CUBE_SUFFIXES:
        from ..io import read_frames
        frames = read_frames(path)
        shape = tuple(frames.shape)
        if hasattr(frames, "file"):
            frames.file.close()
        return {"rows": shape[0], "pixels": shape[-1], "nlos": False, "own_calibration": False, "frames": shape}
    if path.suffix.lower() != ".mat":
        raise ValueError(f"input {path} is neither a capture .mat nor frames ({', '.join(CUBE_SUFFIXES)})")
    try:
        names = {name: shape for name, shape, _ in scipy.io.whosmat(str(path))}
    except Exception as err:  # scipy raises several kinds for a file that is no .mat
        raise ValueError(f"input {path} is not a readable MATLAB .mat file: {err}") from None
    if "image_t" not in names:
        raise ValueError(f"input {path} holds no streak image image_t (variables: {sorted(names)})")
    nlos = False
    if "Calib_Res" in names:
        struct = scipy.io.loadmat(str(path), variable_names=["Calib_Res"])["Calib_Res"]
        fields = set(struct.dtype.names or ())
        nlos = all(f in fields for f in NLOS_FIELDS)
    rows, pixels = names["image_t"]
    return {"rows": int(rows), "pixels": int(pixels), "nlos": nlos, "own_calibration": "Calib_Res" in names,
            "frames": None}


def detect_scene(info: dict) -> tuple[str, str]:
    """``(scene, why)`` for ``scene=auto`` from :func:`inspect_input`."""
    if info["nlos"]:
        return "nlos", "its Calib_Res holds grid_pos, camera_pos, laser_pos and ReceiveDelay (NLOS wall data)"
    if info["frames"] is not None:
        return "planar", f"a frames file {info['frames']}: one image per frame, no calibration to refocus with"
    if info["rows"] == 1:
        return "volume", "image_t is one static sensor line (no time axis): depth from focus"
    return "transient", (f"image_t has {info['rows']} time rows (light in flight); "
                         "scene=transient_volume adds depth per time bin")


def check_scene(cfg: dict, info: dict) -> None:
    """Raise for stages the scene cannot run, an input that contradicts the scene or an option
    value out of range (:func:`check_options`)."""
    from ..infer.flow import parse_rows
    scene, possible = cfg["scene_name"], declared_stages(cfg["scene_name"])
    wrong = [s for s in cfg["stages"] if s not in possible]
    if wrong:
        why = " (one view set: no focal stack)" if scene == "planar" and "depth" in wrong else ""
        raise ValueError(f"scene {scene} cannot run stage(s) {', '.join(wrong)}{why}; its stages: "
                         f"{', '.join(possible)}")
    check_options(cfg)
    if info["frames"] is not None:
        _check_frames(cfg, info)
    if info["nlos"] != (scene == "nlos"):
        raise ValueError(f"input {cfg['input']} is an NLOS capture (Calib_Res has the wall, camera and laser "
                         f"positions), not a {scene} scene: use scene=nlos" if info["nlos"] else
                         f"input {cfg['input']} is no NLOS capture (its Calib_Res lacks grid_pos, camera_pos, "
                         "laser_pos, ReceiveDelay): use scene=transient, volume or planar")
    rows = parse_rows(cfg["rows"], info["rows"], "rows")
    t = rows.stop - rows.start
    if scene == "volume" and t > 1:
        raise ValueError(f"scene volume is static (one sensor line) but {cfg['input']} has {t} time rows: "
                         "use scene=transient_volume, or rows=k for one of them")
    if scene in ("transient", "transient_volume", "nlos") and info["rows"] == 1:
        raise ValueError(f"scene {scene} needs time rows but {cfg['input']} is one static line: "
                         "use scene=volume or planar")
    if scene == "nlos" and cfg["calibration"] is not None:
        raise ValueError("an NLOS capture carries its own Calib_Res (with the wall geometry); drop calibration=")
    if scene == "nlos" and cfg["method"] not in ("fista", "fbp"):
        raise ValueError(f"scene nlos reconstructs the wall with method=fista or fbp, not {cfg['method']}")
    from ..infer import BACKENDS
    if cfg["method"] not in BACKENDS:
        raise ValueError(f"unknown method {cfg['method']!r}; known: {', '.join(sorted(BACKENDS))}")
    model = cfg["model_path"]
    if cfg["method"] in ("onnx", "torch") and not (model and Path(model).is_file()):
        raise ValueError(f"method={cfg['method']} needs model_path=FILE (an exported .onnx or a checkpoint)"
                         + (f"; {model} does not exist" if model else ""))
    if cfg["calibration"] is None and not info["own_calibration"] and info["frames"] is None:
        raise ValueError(f"input {cfg['input']} carries no Calib_Res: give calibration=Calib_Res.mat")
    _check_flow(cfg, {"sinograms", "layout"} if info["frames"] is not None else set())


def check_options(cfg: dict) -> None:
    """The output folder and the values of the run's options and stage switches, checked before any
    stage runs (and by ``--dry-run``); an error names the key, e.g. ``reconstruct.chunk must be an
    integer >= 1, got 0``."""
    import math
    from ..lightfield.depth import DepthOptions
    from ..nlos.phasor import METHODS

    def integer(low):
        return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= low

    def number(low=-math.inf, above=False):
        return lambda v: (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                          and (v > low if above else v >= low))

    def null_or(ok):
        return lambda v: v is None or ok(v)

    flag, one_of = (lambda v: isinstance(v, bool)), (lambda *known: lambda v: v in known)
    rules = [("threads", integer(1), "an integer >= 1"), ("progress", flag, "true or false"),
             ("refocus.shear", null_or(number()), "null (the best shear) or a number"),
             ("reconstruct.iterations", null_or(integer(1)), "null (the default) or an integer >= 1"),
             ("reconstruct.reg", one_of("l1", "tv", "none"), "l1, tv or none"),
             ("reconstruct.weight", number(0), "a finite number >= 0"),
             ("reconstruct.chunk", integer(1), "an integer >= 1"),
             ("reconstruct.support", one_of("disc", "none"), "disc or none"),
             ("reconstruct.all_frames", flag, "true or false"),
             ("deconvolve.iterations", integer(1), "an integer >= 1"),
             ("depth.planes", integer(2), "an integer >= 2"), ("depth.window", integer(1), "an integer >= 1"),
             ("depth.min_confidence", number(0), "a finite number >= 0"), ("depth.stack", flag, "true or false"),
             ("depth.chunk", integer(1), "an integer >= 1"),
             ("depth.iterations", null_or(integer(1)), "null (as reconstruct) or an integer >= 1"),
             ("wall.weight", number(0), "a finite number >= 0"), ("wall.iterations", integer(1), "an integer >= 1"),
             ("phasor.method", one_of(*METHODS), " or ".join(METHODS)), ("phasor.coherence", flag, "true or false"),
             ("phasor.wavelength", number(0, above=True), "a number > 0"),
             ("phasor.cycles", number(0, above=True), "a number > 0"),
             ("phasor.voxel_mm", number(0, above=True), "a number > 0"),
             ("phasor.shape", lambda v: isinstance(v, list) and len(v) == 3 and all(map(integer(1), v)),
              "[Z, Y, X], three integers >= 1"),
             ("phasor.depth_start", null_or(number(0)), "null (one voxel) or a number >= 0")]
    if Path(cfg["output"]).exists() and not Path(cfg["output"]).is_dir():
        raise ValueError(f"output {cfg['output']} is a file; lift run writes into a folder")
    rules += [(f"stages.{name}", flag, "true or false") for name in cfg["stages"]]
    for key, ok, what in rules:
        block, _, name = key.rpartition(".")
        value = (cfg[block] if block else cfg).get(name)
        if not ok(value):
            raise ValueError(f"{key} must be {what}, got {value!r}")
    d = cfg["depth"]
    try:
        DepthOptions(measure=d["measure"], denoise=d["denoise"], fusion=d["fusion"])
    except ValueError as err:
        raise ValueError(f"depth: {err}") from None


def _check_frames(cfg: dict, info: dict) -> None:
    """A frames file: planar or transient, no capture stage, frames that fit the camera."""
    if cfg["scene_name"] not in ("planar", "transient"):
        raise ValueError(f"input {cfg['input']} is a frames file: scene planar or transient reconstructs it; "
                         f"scene {cfg['scene_name']} needs a capture .mat")
    if cfg["calibration"] is not None:
        raise ValueError("a frames file's camera is geometry=..., not calibration=")
    on = [s for s in CAPTURE_STAGES if cfg["stages"].get(s)]
    if on:
        raise ValueError(f"stage(s) {', '.join(on)} need a calibrated capture .mat; input {cfg['input']} is "
                         f"frames {info['frames']} (switch them off: " + " ".join(f"stages.{s}=false" for s in on) + ")")
    g = st.frames_geometry(cfg)
    if info["frames"][1:] not in ((g.n_views, g.n_bins), (g.sensor_length,)):
        raise ValueError(f"frames {info['frames']} fit neither (T, views={g.n_views}, bins={g.n_bins}) sinograms "
                         f"nor (T, sensor_length={g.sensor_length}) lines of geometry {g.name}")


def _check_flow(cfg: dict, given: set[str] = frozenset()) -> None:
    """Every stage that is on gets what it needs from an earlier stage that is on (or ``given``
    by the input, as a frames file's sinograms)."""
    made: set[str] = set(given)
    for name, on in cfg["stages"].items():
        if not on:
            continue
        stage = st.STAGES[name]
        missing = [n for n in stage.needs if n not in made]
        if missing:
            makers = sorted({m for m, s in st.STAGES.items() if set(missing) & set(s.makes)})
            raise ValueError(f"stage {name} needs {', '.join(missing)}, which {' or '.join(makers)} makes; "
                             f"switch it on (+stages.{makers[0]}=true) or {name} off")
        made.update(stage.makes)


# ------------------------------------------------------------------ the plan
def _shapes(cfg: dict, info: dict) -> dict:
    """Sizes the stages work on, from the input's header and the calibration."""
    from ..infer.flow import parse_rows
    from ..io.capture import load_calibration
    rows = parse_rows(cfg["rows"], info["rows"], "rows")
    if info["frames"] is not None:
        g = st.frames_geometry(cfg)
        n, v, bins = g.image_size, g.n_views, g.n_bins
    else:
        calib = load_calibration(cfg["calibration"] or cfg["input"])
        n, v = calib.image_size, calib.n_views
        bins = 2 * int(-(-float(calib.window_widths().max()) // 2)) + 1
    shapes = {"T": rows.stop - rows.start, "L": info["pixels"], "V": v, "B": bins, "N": n,
              "D": int(cfg["depth"]["planes"])}
    if cfg["scene_name"] == "nlos":
        import scipy.io
        struct = scipy.io.loadmat(str(cfg["input"]), variable_names=["Calib_Res"])["Calib_Res"]
        shapes["G"] = int(struct["grid_pos"][0, 0].shape[1])
        shapes["Z"], shapes["Y"], shapes["X"] = (int(s) for s in cfg["phasor"]["shape"])
    return shapes


#: rough rates for :func:`estimate`, measured by ``lift run`` on the shared captures on a busy
#: 2-core machine (README "Scenes: one entry point per scene")
RATES = {"load_s_per_row": 1e-3, "distortion_s_per_row": 1.2e-3, "refocus_s": 20.0,
         "fista_s_per_frame_iter": 1.8e-3, "fbp_s_per_frame": 5e-3, "rl_s_per_frame": 5e-3,
         "depth_s_per_frame_plane": 0.1, "depth_s_per_plane": 1.3, "depth_mb_per_plane": 35.0,
         "wall_s_per_frame_iter": 4.6e-3, "phasor_s_per_voxel_row": 5.3e-6, "pictures_s": 2.0}


def estimate(name: str, cfg: dict, s: dict) -> tuple[str, float, float | None]:
    """``(output shape, MB, seconds)`` of a stage from the sizes ``s`` (:func:`_shapes`): the
    arrays it holds, and :data:`RATES`; rough, to size a run before starting it. Seconds are
    None where no rate was measured (the RSD phasor field)."""
    mb, t, r, l, v, b, n = 1e-6, s["T"], s["rows_all"], s["L"], s["V"], s["B"], s["N"]
    per_frame = (RATES["fista_s_per_frame_iter"] * int(cfg["reconstruct"]["iterations"] or (30 if r > 1 else 50))
                 if cfg["method"] == "fista" else RATES["fbp_s_per_frame"]) * (n / 180) ** 2
    operator = 16 * 4 * v * n * n * mb                  # sparse A: ~4 bins per pixel and view
    if name == "load" and s.get("frames"):
        return f"frames {s['frames']} (read lazily)", 0.0, 0.1
    if name == "load":
        return f"streak ({r}, {l})", 6 * 8 * r * l * mb, RATES["load_s_per_row"] * r
    if name == "distortion":
        return f"image ({t}, {l})", 11 * 8 * r * l * mb, RATES["distortion_s_per_row"] * r
    if name == "refocus":
        return "shear", 10 * operator, RATES["refocus_s"]
    if name == "sinogram":
        return f"sinograms ({t}, {v}, {b})", (8 * t * v * b + 24 * t * l) * mb, 2e-4 * t
    if name == "reconstruct":
        chunk = min(t, int(cfg["reconstruct"]["chunk"]))
        return f"cube ({t}, {n}, {n}) -> cube.h5", operator + 40 * chunk * n * n * mb, per_frame * t
    if name == "deconvolve":
        chunk = min(t, int(cfg["reconstruct"]["chunk"]))
        return f"cube ({t}, {n}, {n}) -> cube_deconvolved.h5", 40 * chunk * n * n * mb, RATES["rl_s_per_frame"] * t
    if name == "depth":
        d, chunk = s["D"], min(t, int(cfg["depth"]["chunk"]))
        stack = f", stack ({t}, {d}, {n}, {n})" if cfg["depth"]["stack"] else ""
        return (f"depth, all_in_focus ({t}, {n}, {n}){stack} -> depth.h5",
                RATES["depth_mb_per_plane"] * d + 60 * chunk * d * n * n * mb,
                RATES["depth_s_per_plane"] * d + (per_frame + RATES["depth_s_per_frame_plane"]) * d * t)
    if name == "wall":
        g = s["G"]
        wall_frame = RATES["wall_s_per_frame_iter"] * int(cfg["wall"]["iterations"]) * (n / 180) ** 2
        # the wall cube spans all r streak rows (the unwarp moves series across the window)
        return f"wall ({g}, {g}, {r})", operator + (16 * t * n * n + 44 * g * g * r) * mb, wall_frame * t
    if name == "phasor":
        vox = s["Z"] * s["Y"] * s["X"]
        return (f"hidden ({s['Z']}, {s['Y']}, {s['X']}) -> hidden.h5", (16 * vox + 80 * s["G"] ** 2 * r) * mb,
                RATES["phasor_s_per_voxel_row"] * vox * t if cfg["phasor"]["method"] == "backprojection" else None)
    return "PNG", 30.0, RATES["pictures_s"]


def plan(cfg: dict, info: dict) -> list[dict]:
    """``[{"name", "on", "shape", "mb", "seconds"}]`` for the scene's stages in order."""
    shapes = {**_shapes(cfg, info), "rows_all": info["rows"], "frames": info["frames"]}
    out = []
    for name, on in cfg["stages"].items():
        shape, mb, sec = estimate(name, cfg, shapes) if on else ("-", 0.0, 0.0)
        out.append({"name": name, "on": bool(on), "shape": shape, "mb": round(mb, 1),
                    "seconds": None if sec is None else round(sec, 1)})
    return out


def format_plan(cfg: dict, why: str, steps: list[dict]) -> str:
    lines = [f"scene {cfg['scene_name']}" + (f" (auto: {why})" if why else ""),
             f"{'stage':<12}{'on':<5}{'output':<66}{'~MB':>8}{'~s':>8}"]
    for s in steps:
        sec = "?" if s["seconds"] is None else f"{s['seconds']:.1f}"
        lines.append(f"{s['name']:<12}{'yes' if s['on'] else 'no':<5}{s['shape']:<66}{s['mb']:>8.0f}{sec:>8}")
    on = [s for s in steps if s["on"]]
    unknown = [s["name"] for s in on if s["seconds"] is None]
    lines.append(f"estimated: peak ~{max((s['mb'] for s in on), default=0):.0f} MB above the interpreter, "
                 f"~{sum(s['seconds'] or 0 for s in on):.0f} s" + (f" + {', '.join(unknown)} (no rate measured)"
                                                                 if unknown else ""))
    return "\n".join(lines)


# ------------------------------------------------------------------ running
def _peak_reset() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")   # resets VmHWM (Linux)
    except OSError:
        pass


def _status_mb(key: str) -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def _peak_mb() -> float:
    """Peak resident memory since :func:`_peak_reset` (MB); the process's peak off Linux."""
    peak = _status_mb("VmHWM:")
    if peak is None:
        import resource
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return peak


def _rss_mb() -> float:
    return _status_mb("VmRSS:") or 0.0


def checksum(path) -> dict:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return {"path": str(path), "bytes": Path(path).stat().st_size, "sha256": h.hexdigest()}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("lift-dl")
    except PackageNotFoundError:
        return "unknown"


def prepare(overrides: list[str]) -> tuple[dict, str, dict]:
    """(config, why auto picked the scene or "", input info), checked."""
    cfg = compose(overrides)
    info = inspect_input(cfg["input"])
    why = ""
    if cfg["scene_name"] == "auto":
        scene, why = detect_scene(info)
        cfg = compose([o for o in overrides if o.split("=", 1)[0].lstrip("+") != "scene"] + [f"scene={scene}"])
    if info["frames"] is not None:           # the capture stages do not apply to frames
        user = {o.lstrip("+").split("=", 1)[0] for o in overrides}
        for name in CAPTURE_STAGES:
            if name in cfg["stages"] and f"stages.{name}" not in user:
                cfg["stages"][name] = False
    if cfg["calibration"] is not None and not Path(cfg["calibration"]).is_file():
        raise ValueError(f"calibration {cfg['calibration']} does not exist")
    check_scene(cfg, info)
    return cfg, why, info


def run_scene(cfg: dict, why: str = "") -> dict:
    """Run the stages that are on, in order; write and return ``run.json``."""
    import torch
    from ..files import atomic_write_text
    out = Path(cfg["output"])
    out.mkdir(parents=True, exist_ok=True)
    inputs = [checksum(p) for p in (cfg["input"], cfg["calibration"]) if p is not None]
    ctx = st.Context(cfg, out)
    record = {"scene": cfg["scene_name"], "why": why, "stages": [], "inputs": inputs, "config": cfg,
              "version": _version(), "outputs": [], "notes": ctx.notes}
    threads, started = torch.get_num_threads(), time.time()
    torch.set_num_threads(int(cfg["threads"]))
    try:
        for name, on in cfg["stages"].items():
            entry = {"name": name, "ran": False, "seconds": 0.0, "peak_mb": 0.0}
            record["stages"].append(entry)
            if not on:
                continue
            _peak_reset()
            before, t0 = _rss_mb(), time.perf_counter()
            try:
                getattr(st, name)(ctx)
            except Exception as err:
                entry["error"] = f"{type(err).__name__}: {err}"
                raise
            finally:
                entry["seconds"] = round(time.perf_counter() - t0, 3)
                entry["peak_mb"] = round(_peak_mb(), 1)
                entry["added_mb"] = round(entry["peak_mb"] - before, 1)
            entry["ran"] = True
    finally:
        torch.set_num_threads(threads)
        record["outputs"] = sorted(p.name for p in out.iterdir()            # what this run wrote
                                   if p.is_file() and p.name != "run.json" and p.stat().st_mtime >= started - 1)
        atomic_write_text(out / "run.json", json.dumps(record, indent=1, default=str))
    return record
