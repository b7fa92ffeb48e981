"""ONNX export of a trained DANN, its verification, and loading for inference.

The exported graph is the whole DANN, adjoint layer included (gather, multiply,
sum, conv only), in eval mode, with a dynamic leading (frames) axis. The file's
metadata holds everything an acquisition loop needs to refuse data it was not
made for: the geometry (JSON) and fingerprint, the input layout, the
normalisation, the training run id and the LIFT-DL version.

Every export is verified before it replaces anything: ``onnx.checker`` full check,
then onnxruntime against eager torch on held-out frames (max abs difference at
most ``atol``, 1e-4 in float32). A failing export leaves any earlier file untouched.
"""
from __future__ import annotations

import json
import os
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import ExpectedError
from .files import temp_path
from .geometry import LiftGeometry

INPUT_LAYOUTS = ("sinogram", "sensor")
NORMALISATION = ("back-projection scaled by a per-frame mean |A^T y| (photon-level free); "
                 "the output is multiplied back by it")


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("lift-dl")
    except Exception:  # running from a source tree without installation
        return "unknown"


class ExportVerificationError(ExpectedError, RuntimeError):
    """onnxruntime's output differs from torch's by more than the tolerance."""


def input_shape(geometry: LiftGeometry, layout: str) -> tuple[int, ...]:
    """Trailing input dims for a layout: (V, B) for sinograms, (sensor_length,) for lines."""
    if layout not in INPUT_LAYOUTS:
        raise ValueError(f"unknown input layout {layout!r}; known: {INPUT_LAYOUTS}")
    return (geometry.n_views, geometry.n_bins) if layout == "sinogram" else (geometry.sensor_length,)


def export_onnx(model: torch.nn.Module, path: str | os.PathLike, layout: str = "sinogram",
                run_id: str = "", verify_frames: torch.Tensor | None = None, atol: float = 1e-4,
                opset: int = 17) -> dict[str, Any]:
    """Export ``model`` (a DANN) to ``path`` atomically and verify it.

    Args:
        model: the DANN (its ``geometry`` sets the input shape).
        path: the .onnx file to write.
        layout: "sinogram" (frames, V, B) or "sensor" (frames, sensor_length).
        run_id: training run id stored in the metadata.
        verify_frames: held-out inputs for the onnxruntime-vs-torch check; random
            non-negative frames when None.
        atol: largest allowed max abs difference between onnxruntime and torch.

    Returns:
        The verification record: ``max_abs_diff``, ``frames``, ``path``, metadata.
    """
    import onnx

    path = Path(path)
    g: LiftGeometry = model.geometry
    tail = input_shape(g, layout)
    model = model.eval()
    if verify_frames is None:
        verify_frames = torch.rand((8, *tail), generator=torch.Generator().manual_seed(0))
    verify_frames = torch.as_tensor(verify_frames, dtype=torch.float32)
    if tuple(verify_frames.shape[1:]) != tail:
        raise ValueError(f"verify_frames must be (frames, {', '.join(map(str, tail))}) for layout "
                         f"{layout!r}, got {tuple(verify_frames.shape)}")
    metadata = {"lift_dl.geometry": g.to_json(), "lift_dl.fingerprint": g.fingerprint(),
                "lift_dl.input_layout": layout, "lift_dl.input_shape": json.dumps(["frames", *tail]),
                "lift_dl.output_shape": json.dumps(["frames", *model.output_dims]),
                "lift_dl.normalisation": NORMALISATION, "lift_dl.run_id": str(run_id),
                "lift_dl.version": _version(), **model.export_metadata()}
    if path.suffix.lower() != ".onnx":
        raise ValueError(f"output {path} must be an .onnx file" + (" (it is a folder)" if path.is_dir() else ""))
    tmp = str(temp_path(path))   # the usual file mode, not mkstemp's 0600
    try:
        example = verify_frames[:2]
        with torch.no_grad(), warnings.catch_warnings():
            # the TorchScript exporter is deprecated upstream but is the one that keeps
            # the graph to plain ops and a dynamic frames axis here
            warnings.simplefilter("ignore", DeprecationWarning)
            # strided slices (stride-f folds) stay as Slice ops: the exporter says so once per slice
            warnings.filterwarnings("ignore", message="Constant folding - Only steps=1", category=UserWarning)
            torch.onnx.export(model, (example,), tmp, input_names=["data"], output_names=["image"],
                              dynamic_axes={"data": {0: "frames"}, "image": {0: "frames"}},
                              opset_version=opset, dynamo=False)
        proto = onnx.load(tmp)
        _share_constants(proto)
        for k, v in metadata.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = k, v
        onnx.save(proto, tmp)
        onnx.checker.check_model(tmp, full_check=True)
        diff = _max_abs_diff(tmp, model, verify_frames)
        if not diff <= atol:
            raise ExportVerificationError(f"ONNX export failed verification: onnxruntime differs from torch by "
                               f"{diff:.3g} > {atol:g}; {path} was not replaced")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return {"path": str(path), "max_abs_diff": diff, "frames": int(verify_frames.shape[0]), **metadata}


def _share_constants(proto) -> None:
    """Keep one of every set of identical Constant nodes (the tracer writes a buffer used K
    times, such as the LPD's operator blocks, as K constants) and point their users at it."""
    import hashlib

    first: dict[tuple, str] = {}
    rename: dict[str, str] = {}
    keep = []
    for node in proto.graph.node:
        for i, name in enumerate(node.input):
            if name in rename:
                node.input[i] = rename[name]
        if node.op_type == "Constant" and len(node.attribute) == 1 and node.attribute[0].name == "value":
            t = node.attribute[0].t
            key = (t.data_type, tuple(t.dims), hashlib.sha256(t.SerializeToString()).hexdigest())
            if key in first:
                rename[node.output[0]] = first[key]
                continue
            first[key] = node.output[0]
        keep.append(node)
    for out in proto.graph.output:
        if out.name in rename:
            raise RuntimeError(f"ONNX export: graph output {out.name} is a shared constant")
    del proto.graph.node[:]
    proto.graph.node.extend(keep)


def _max_abs_diff(path: str, model: torch.nn.Module, frames: torch.Tensor) -> float:
    session = OnnxModel(path).session
    got = session.run(None, {"data": frames.numpy()})[0]
    with torch.no_grad():
        want = model(frames).numpy()
    return float(np.max(np.abs(got - want)))


@dataclass
class OnnxModel:
    """An exported DANN opened for inference, with its metadata checked.

    Raises ValueError for a missing, truncated or foreign file (no LIFT-DL metadata)
    and names the file; a missing external-data file is reported the same way.
    """

    path: str
    threads: int = 0
    providers: tuple[str, ...] | None = None

    def __post_init__(self):
        import onnxruntime as ort

        p = Path(self.path)
        if not p.is_file():
            raise ValueError(f"ONNX model {p} is a folder; give the .onnx file" if p.is_dir()
                             else f"ONNX model {p} does not exist")
        if isinstance(self.threads, bool) or int(self.threads) != self.threads or self.threads < 0:
            raise ValueError(f"onnxruntime threads must be an integer >= 0 (0: its default), got {self.threads!r}")
        self._wider: dict[int, OnnxModel] = {}
        options = ort.SessionOptions()
        if self.threads:
            options.intra_op_num_threads = int(self.threads)
        # Worker threads sleep between ops instead of spinning: on a busy 2-core machine spinning
        # burnt 1-2 of the 4-5 CPU-seconds of a 1016-row capture (README, real camera).
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        available = ort.get_available_providers()
        providers = list(self.providers or [q for q in ("CUDAExecutionProvider", "CPUExecutionProvider")
                                            if q in available])
        try:    # onnxruntime parses and checks the graph; `onnx` (1-3 s to import) only says why it failed
            self.session = ort.InferenceSession(str(p), options, providers=providers)
        except Exception as err:
            _diagnose(p)
            raise ValueError(f"onnxruntime cannot open {p}: {err}") from None
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        if "lift_dl.geometry" not in meta:
            raise ValueError(f"{p} carries no LIFT-DL metadata (lift_dl.geometry); it was not exported by "
                             "`export/export_onnx.py`")
        self.metadata = meta
        self.geometry = LiftGeometry.from_json(meta["lift_dl.geometry"])
        if self.geometry.fingerprint() != meta.get("lift_dl.fingerprint"):
            raise ValueError(f"{p}: geometry metadata does not match its fingerprint; the file was altered")
        self.layout = meta.get("lift_dl.input_layout", "sinogram")
        planes = json.loads(meta["lift_dl.planes"]) if "lift_dl.planes" in meta else None
        #: a focal-stack DANN's planes: shears (D,) and bin offsets (D, V); None for one image per frame
        self.shears = None if planes is None else np.asarray(planes["shears"], dtype=np.float64)
        self.offsets = None if planes is None else np.asarray(planes["offsets"], dtype=np.float64)

    @property
    def input_shape(self) -> tuple[int, ...]:
        return input_shape(self.geometry, self.layout)

    def with_threads(self, threads: int) -> "OnnxModel":
        """This model on ``threads`` intra-op threads: itself, or a second session, opened once and kept."""
        if threads == self.threads:
            return self
        if threads not in self._wider:
            self._wider[threads] = OnnxModel(self.path, threads=threads, providers=self.providers)
        return self._wider[threads]

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """(T, *input_shape) float32 -> (T, N, N), or (T, D, N, N) for a focal-stack DANN."""
        frames = np.ascontiguousarray(frames, dtype=np.float32)
        if tuple(frames.shape[1:]) != self.input_shape or frames.ndim != 1 + len(self.input_shape):
            raise ValueError(f"{self.path} expects frames of shape (T, {', '.join(map(str, self.input_shape))}) "
                             f"({self.layout}, geometry {self.geometry.fingerprint()}), got {frames.shape}")
        return self.session.run(None, {"data": frames})[0]


def _diagnose(p: Path) -> None:
    """Raise the reason an ONNX file does not open: truncated or corrupt, or external data missing."""
    import onnx
    if zipfile.is_zipfile(p):
        raise ValueError(f"{p} is a training checkpoint (torch.save), not an exported ONNX model: take it where a "
                         f"checkpoint is taken (lift reconstruct --method torch), or export it: python "
                         f"export/export_onnx.py checkpoint={p} output=MODEL.onnx")
    try:
        proto = onnx.load(str(p), load_external_data=False)
    except Exception as err:
        raise ValueError(f"{p} is not a readable ONNX model (truncated or corrupt?): {err}") from None
    missing = [t.name for t in proto.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL
               and not (p.parent / {e.key: e.value for e in t.external_data}.get("location", "")).is_file()]
    if missing:
        raise ValueError(f"{p}: external-data file(s) for {missing[:3]} are missing next to the model")
    try:
        onnx.checker.check_model(str(p))
    except Exception as err:
        raise ValueError(f"{p} is not a readable ONNX model (truncated or corrupt?): {err}") from None


def export_checkpoint(checkpoint: str | os.PathLike, output: str | os.PathLike, layout: str = "sinogram",
                      data: str | os.PathLike | None = None, frames: int = 32, atol: float = 1e-4) -> dict:
    """Export a training checkpoint's DANN; verify on ``frames`` held-out frames of
    ``data`` (a dataset .h5 of the same geometry) or on random frames when None."""
    from .train.checkpoints import load_model

    if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
        raise ValueError(f"frames must be a positive integer (frames that verify the export), got {frames!r}")
    if isinstance(atol, bool) or not (isinstance(atol, (int, float)) and 0 < atol < float("inf")):
        raise ValueError(f"atol must be a finite number > 0 (the largest |onnxruntime - torch|), got {atol!r}")
    ckpt = Path(checkpoint)
    model = load_model(ckpt)
    verify = None
    if data is not None:
        from .data import LiftDataset
        ds = LiftDataset(data, geometry=model.geometry)
        verify = ds.batch(range(min(frames, len(ds))))[0]
        if layout == "sensor":
            verify = model.geometry.sinogram_to_sensor(verify)
    run_id = ckpt.resolve().parent.parent.name
    return export_onnx(model, output, layout=layout, run_id=run_id, verify_frames=verify, atol=atol)
