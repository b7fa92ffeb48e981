"""Training of a learned model (``model=dann``, ``lpd`` or ``unrolled``) driven by the Hydra config of ``train.py`` (see ``configs/train.yaml``).

One call of :func:`run` trains (or continues) the run in ``cfg.run_dir``:

* ``checkpoints/last.ckpt`` every ``trainer.checkpoint_every_n_steps`` optimiser
  steps and at each epoch end, ``checkpoints/best.ckpt`` at the best validation PSNR,
  both written atomically; ``resume=auto`` continues from ``last.ckpt`` and, on CPU,
  ends with the same weights as an uninterrupted run (the data order is a function of
  seed and epoch, and the position inside the epoch is saved with the RNG states);
* ``metrics.csv`` (one row per epoch; TensorBoard events too if it is installed);
* ``metrics.json``: the model (under its kind: ``dann``, ``lpd``, ``unrolled``), tuned FISTA-TV and
  FBP on the test split.

``trainer.loss=measurement_only`` trains from the measurements alone (see
:mod:`lift_dl.train.losses`; the images of the data are then used only to report PSNR,
and ``best.ckpt`` is the last epoch); with ``data.measurements`` (data without images)
validation and ``metrics.json`` give the data residual ``|A f(y) - y| / |y|`` instead;
``trainer.init_from=PATH`` starts a fresh run from the weights of another run's checkpoint
(fine-tuning; a DANN checkpoint initialises an unrolled model's DANN part); ``evaluate=PATH``
trains nothing: the checkpoint's model, tuned FISTA-TV and FBP on the run's own splits (e.g. a
larger ``data.n_test``) -> ``metrics.json``, as a finished run evaluates;
``trainer.initialiser_fraction=F`` trains an unrolled model's initialiser alone for the first
F of the steps, then the whole model (one run from random weights);
``trainer.lr_ratios={PREFIX: R}`` trains the parameters whose names start with PREFIX at R times the
learning rate (e.g. new parts of a fine-tuned model faster than the rest);
``trainer.channels_last=true`` trains with the convolutions' weights in NHWC order (the same model
up to float rounding, a faster step on a CPU; checkpoints, evaluation and export as without it).
"""
from __future__ import annotations

import json
import logging
import math
import random
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from ..progress import tqdm

from ..cores import busy_cores_warning
from ..errors import ExpectedError
from ..files import atomic_write_csv, atomic_write_text
from ..geometry import LiftGeometry
from ..data import LiftDataset
from ..data.synthetic import check_scene_reuse
from ..data.noise import NoiseModel
from ..models import LiftModel, model_from_config
from ..models.dann import unet_config
from ..models.unrolled import unrolled_config
from ..operator import LiftOperator
from . import distributed as D
from .checkpoints import (CheckpointError, capture_rng, load_checkpoint, load_model,
                          model_from_checkpoint, restore_rng, save_checkpoint)
from .data import build_splits, file_source, split_source
from .losses import LOSSES, MeasurementOnlyLoss, SupervisedLoss, check_supervised_options, ema_update, make_teacher
from .record import check_same_config, config_hash, save_hydra_record
from ..recon import fbp, fista
from .evaluation import (bar_resolution, data_residual, evaluate_fbp, evaluate_fista, evaluate_model,
                         evaluate_residual, missing_wedge, score, split_groups, timed_batches, tune_fista)

log = logging.getLogger(__name__)

SCHEDULERS = ("cosine", "constant")
CSV_FIELDS = ("epoch", "global_step", "train_loss", "val_loss", "val_psnr", "val_ssim", "lr",
              "epoch_s", "images_per_s")


class TrainingDiverged(ExpectedError, RuntimeError):
    """The loss or the gradients became NaN or Inf."""


@dataclass
class Progress:
    """Where training stands; saved in every checkpoint."""

    epoch: int = 0            # completed epochs
    batch: int = 0            # optimiser steps done inside the current epoch
    global_step: int = 0
    best_psnr: float = -math.inf
    loss_sum: float = 0.0     # running sum of the current epoch's batch losses
    train_s: float = 0.0      # wall time spent training, all sessions


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def learning_rate(optim_cfg: DictConfig, step: int, total_steps: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) out of ``total_steps``."""
    base = float(optim_cfg.optimizer.lr)
    warmup = int(optim_cfg.get("warmup_steps", 0))
    if step < warmup:
        return base * (step + 1) / warmup
    if optim_cfg.scheduler == "constant":
        return base
    frac = min(1.0, (step - warmup) / max(1, total_steps - warmup))
    low = float(optim_cfg.get("min_lr_ratio", 0.0))
    return base * (low + (1.0 - low) * 0.5 * (1.0 + math.cos(math.pi * frac)))


def initialiser_steps(cfg: DictConfig, total_steps: int) -> int:
    """Optimiser steps at the start of the run that train the initialiser alone:
    ``int(trainer.initialiser_fraction * total_steps)``."""
    return int(float(cfg.trainer.get("initialiser_fraction", 0.0)) * total_steps)


def phase_learning_rate(cfg: DictConfig, step: int, total_steps: int) -> float:
    """:func:`learning_rate` with W = :func:`initialiser_steps` > 0: the schedule runs over the
    W warm-up steps, then restarts over the rest at ``trainer.joint_lr_ratio`` times the rate.
    With ``trainer.loss=measurement_only`` all of it times ``trainer.measurement.lr_scale``."""
    scale = 1.0
    if cfg.trainer.get("loss", "supervised") == "measurement_only":
        scale = float((cfg.trainer.get("measurement") or {}).get("lr_scale", 1.0))
    warm = initialiser_steps(cfg, total_steps)
    if step < warm:
        return scale * learning_rate(cfg.optim, step, warm)
    ratio = float(cfg.trainer.get("joint_lr_ratio", 1.0)) if warm else 1.0
    return scale * ratio * learning_rate(cfg.optim, step - warm, total_steps - warm)


def check_config(cfg: DictConfig) -> None:
    """Clear errors for values Hydra cannot check itself."""
    def positive_int(value, name, minimum=1):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")

    positive_int(cfg.seed, "seed", 0)
    positive_int(cfg.trainer.max_epochs, "trainer.max_epochs")
    positive_int(cfg.trainer.checkpoint_every_n_steps, "trainer.checkpoint_every_n_steps", 0)
    positive_int(cfg.trainer.log_every_n_steps, "trainer.log_every_n_steps")
    positive_int(cfg.data.batch_size, "data.batch_size")
    positive_int(cfg.data.get("num_workers", 0), "data.num_workers", 0)
    for key in ("batch_size", "fista_max_iter", "tune_frames"):
        positive_int(cfg.eval[key], f"eval.{key}")
    clip = cfg.trainer.get("gradient_clip_val") or 0.0
    if isinstance(clip, bool) or not isinstance(clip, (int, float)) or not 0 <= clip < math.inf:
        raise ValueError(f"trainer.gradient_clip_val must be a finite number >= 0 (0: no clipping), got {clip!r}")
    for split in ("n_train", "n_val", "n_test"):
        positive_int(cfg.data[split], f"data.{split}")
    if cfg.optim.scheduler not in SCHEDULERS:
        raise ValueError(f"optim.scheduler must be one of {SCHEDULERS}, got {cfg.optim.scheduler!r}")
    positive_int(cfg.optim.get("warmup_steps", 0), "optim.warmup_steps", 0)
    low = cfg.optim.get("min_lr_ratio", 0.0)
    if isinstance(low, bool) or not isinstance(low, (int, float)) or not 0 <= low <= 1:
        raise ValueError(f"optim.min_lr_ratio must be a number in [0, 1], got {low!r}")
    if cfg.get("evaluate") is not None and not Path(str(cfg.evaluate)).is_file():
        raise ValueError(f"evaluate must be null or an existing checkpoint file, got {cfg.evaluate!r}")
    if cfg.resume not in (None, "auto") and not Path(str(cfg.resume)).is_file():
        raise ValueError(f"resume must be null, 'auto' or an existing checkpoint file, got {cfg.resume!r}")
    if cfg.get("threads") is not None:
        positive_int(cfg.threads, "threads")
    if cfg.trainer.get("loss", "supervised") not in LOSSES:
        raise ValueError(f"trainer.loss must be one of {LOSSES}, got {cfg.trainer.loss!r}")
    if cfg.data.get("measurements") and cfg.trainer.get("loss", "supervised") != "measurement_only":
        raise ValueError(f"data.measurements={cfg.data.measurements} holds no images to supervise with: "
                         "pass trainer.loss=measurement_only")
    fraction = cfg.trainer.get("initialiser_fraction", 0.0)
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 <= fraction < 1:
        raise ValueError(f"trainer.initialiser_fraction must be a number in [0, 1), got {fraction!r}")
    reuse = cfg.data.get("scene_reuse", 1)
    check_scene_reuse(reuse, cfg.data.n_train, cfg.data.get("scene_transforms", "all"), "data.", "data.n_train")
    if reuse > 1 and not cfg.data.on_the_fly:
        raise ValueError(f"data.scene_reuse={reuse} reuses scenes rendered on the fly: set data.on_the_fly=true")
    fused = cfg.optim.optimizer.get("fused", False)
    if not isinstance(fused, bool):
        raise ValueError(f"optim.optimizer.fused must be true or false, got {fused!r}")
    if fused and tuple(int(v) for v in torch.__version__.split(".")[:2]) < (2, 4):
        raise ValueError(f"optim.optimizer.fused=true needs torch >= 2.4 (fused Adam on the CPU); this is "
                         f"torch {torch.__version__}: set optim.optimizer.fused=false")
    if not isinstance(cfg.trainer.get("channels_last", False), bool):
        raise ValueError(f"trainer.channels_last must be true or false, got {cfg.trainer.channels_last!r}")
    if not float(cfg.trainer.get("joint_lr_ratio", 1.0)) > 0:
        raise ValueError(f"trainer.joint_lr_ratio must be > 0, got {cfg.trainer.joint_lr_ratio!r}")
    check_supervised_options(cfg.trainer.get("mc_weight", 0.0), cfg.trainer.get("image_loss", "mse"),
                             cfg.trainer.get("edge_weight", 0.0), cfg.trainer.get("mc_metric", "data"),
                             cfg.trainer.get("mc_eps", 0.01))
    init = cfg.trainer.get("init_from")
    if init is not None and not Path(str(init)).is_file():
        raise ValueError(f"trainer.init_from must be null or an existing checkpoint file, got {init!r}")
    ratios = cfg.trainer.get("lr_ratios") or {}
    if not isinstance(ratios, (dict, DictConfig)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in ratios.values()):
        raise ValueError(f"trainer.lr_ratios must map parameter-name prefixes to numbers > 0, got {ratios!r}")


def parameter_groups(model: torch.nn.Module, ratios: Any) -> list[dict[str, Any]]:
    """The optimiser's parameter groups for ``trainer.lr_ratios`` ({name prefix: ratio}): each parameter
    in the group of the longest prefix its name starts with (``lr_ratio`` that ratio), the rest at 1.
    Raises ValueError naming a prefix that matches no parameter."""
    ratios = {str(k): float(v) for k, v in dict(ratios or {}).items()}
    groups: dict[str, list[torch.nn.Parameter]] = {k: [] for k in ["", *ratios]}
    for name, p in model.named_parameters():
        groups[max((k for k in ratios if name.startswith(k)), key=len, default="")].append(p)
    unused = [k for k in ratios if not groups[k]]
    if unused:
        tops = sorted({n.split(".")[0] for n, _ in model.named_parameters()})
        raise ValueError(f"trainer.lr_ratios: no parameter of the {getattr(model, 'kind', 'model')} starts with "
                         f"{unused}; its parameters start with {tops}")
    return [{"params": ps, "lr_ratio": ratios.get(k, 1.0)} for k, ps in groups.items() if ps]


def _checkpoint_to_resume(cfg: DictConfig, ckpt_dir: Path) -> Path | None:
    last = ckpt_dir / "last.ckpt"
    if cfg.resume is None:
        if last.exists():
            raise ValueError(f"{ckpt_dir.parent} already holds {last.name} from an earlier run; pass resume=auto "
                             "to continue it, or choose another hydra.run.dir")
        return None
    if cfg.resume == "auto":
        return last if last.exists() else None
    return Path(str(cfg.resume))


def build_model(cfg: DictConfig, geometry: LiftGeometry) -> LiftModel:
    """The model ``cfg.model`` describes (``name``: dann (default), lpd or unrolled) for ``geometry``."""
    return model_from_config({**OmegaConf.to_container(cfg.model, resolve=True), "geometry": geometry.to_dict()})


def _init_weights(state: dict[str, Any], model: LiftModel, path: Path) -> None:
    """``trainer.init_from``: the checkpoint's weights into ``model``. A checkpoint of another
    kind (a DANN for ``model=unrolled``) or with other options (fewer stages, no TV stages) fills
    the parts it has; every one of its tensors must exist in the model with the same shape."""
    _check_compatible(state, model, path, same_model=False)     # the camera must match either way
    if _model_differences(state, model) is None:
        model.load_state_dict(state["model"])
        return
    ours = model.state_dict()
    bad = [k for k, v in state["model"].items() if k not in ours or ours[k].shape != v.shape]
    if bad:
        raise CheckpointError(f"checkpoint {path} holds a {state['model_config'].get('name', 'dann')} whose "
                              f"weights {bad[:3]}{'...' if len(bad) > 3 else ''} do not fit this run's "
                              f"{model.kind} (another U-net or camera size?)")
    missing = model.load_state_dict(state["model"], strict=False).missing_keys
    log.info("%s: %d tensors from the checkpoint, %d start fresh", path, len(state["model"]), len(missing))


def _model_differences(state: dict[str, Any], model: LiftModel) -> str | None:
    """None when the checkpoint's model options (the camera aside) are ``model``'s, else both, shown."""
    theirs = dict(state["model_config"])
    if theirs.get("name", "dann") in ("dann", "unrolled"):   # options added later take their defaults
        theirs["unet"] = unet_config(theirs.get("unet"))
    if theirs.get("name") == "unrolled":
        theirs["unrolled"] = unrolled_config(theirs.get("unrolled"))
    theirs, ours = ({k: v for k, v in c.items() if k != "geometry"} for c in (theirs, model.config()))
    return None if theirs == ours else f"a different model ({theirs}) than this run's ({ours})"


def _check_compatible(state: dict[str, Any], model: LiftModel, path: Path, same_model: bool = True) -> None:
    theirs = state["model_config"]["geometry"]
    fp = LiftGeometry.from_dict(theirs).fingerprint()
    if fp != model.geometry.fingerprint():
        raise CheckpointError(f"checkpoint {path} was trained for geometry {theirs.get('name')} ({fp}); "
                              f"this run's camera is {model.geometry.name} ({model.geometry.fingerprint()}): "
                              f"{LiftGeometry.from_dict(theirs).differences(model.geometry)}")
    differences = _model_differences(state, model) if same_model else None
    if differences is not None:
        raise CheckpointError(f"checkpoint {path} holds {differences}")


class _Writers:
    """metrics.csv (rewritten atomically from the history) and optional TensorBoard."""

    def __init__(self, run_dir: Path, purge_step: int, enabled: bool):
        self.csv_path = run_dir / "metrics.csv"
        self.tb = None
        if not enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            log.info("tensorboard is not installed: metrics go to %s only", self.csv_path)
        else:
            self.tb = SummaryWriter(str(run_dir / "tensorboard"), purge_step=purge_step)

    def scalar(self, tag: str, value: float, step: int) -> None:
        if self.tb is not None:
            self.tb.add_scalar(tag, value, step)

    def epoch(self, history: list[dict[str, Any]]) -> None:
        atomic_write_csv(self.csv_path, history, CSV_FIELDS)
        row = history[-1]
        for key in ("train_loss", "val_loss", "val_psnr", "val_ssim", "lr"):
            self.scalar(f"epoch/{key}", row[key], row["global_step"])

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def validate(model: LiftModel, y: torch.Tensor, x: torch.Tensor | None, batch_size: int,
             device: torch.device) -> dict[str, float]:
    """Validation loss (MSE), PSNR and SSIM (frames with light, see
    :func:`~lift_dl.train.evaluation.score`) of ``model`` (left in train mode); without
    truth (``x`` None) the loss is the data residual and PSNR / SSIM are NaN."""
    model.eval()
    try:
        pred, _ = timed_batches(model, y, batch_size, device, warmup=0)
    finally:
        model.train()
    if x is None:
        return {"val_loss": data_residual(LiftOperator(model.geometry), pred, y, batch_size),
                "val_psnr": math.nan, "val_ssim": math.nan}
    scored = score(pred, x)
    return {"val_loss": float(torch.nn.functional.mse_loss(pred, x)),
            **{f"val_{k}": scored[k] for k in ("psnr", "ssim")}}


def run(cfg: DictConfig) -> dict[str, Any]:
    """Train, checkpoint and evaluate as ``cfg`` says; returns the ``metrics.json`` content
    (an empty dict on ranks other than 0)."""
    check_config(cfg)
    threads = torch.get_num_threads()
    if cfg.get("threads") is not None:  # sweeps running jobs side by side cap each job's threads
        torch.set_num_threads(int(cfg.threads))
    ctx = D.setup(str(cfg.device))
    if ctx.device.type == "cpu" and ctx.is_main and (busy := busy_cores_warning(torch.get_num_threads())):
        log.warning("%s (threads=1)", busy)
    deterministic = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(bool(cfg.trainer.deterministic), warn_only=True)
    try:
        return _run(cfg, ctx)
    finally:  # a run called in-process leaves the caller's torch settings as they were
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic[0], warn_only=deterministic[1])
        if ctx.distributed and dist.is_initialized():
            dist.destroy_process_group()


def _run(cfg: DictConfig, ctx: D.DistContext) -> dict[str, Any]:
    run_dir = Path(str(cfg.run_dir))
    ckpt_dir = run_dir / "checkpoints"
    metrics_path = run_dir / "metrics.json"
    seed_everything(int(cfg.seed))

    try:
        geometry = LiftGeometry.from_dict(OmegaConf.to_container(cfg.camera, resolve=True))
    except (TypeError, ValueError) as err:
        raise ValueError(f"camera: {err}") from None
    if ctx.is_main and ctx.distributed:
        log.info("distributed training: %d ranks (%s backend), device %s", ctx.world_size,
                 dist.get_backend(), ctx.device)
    model = build_model(cfg, geometry).to(ctx.device)
    if cfg.trainer.get("channels_last", False):   # NHWC convolution weights: their outputs follow them
        for m in model.modules():
            if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                m.to(memory_format=torch.channels_last)
    if cfg.trainer.get("initialiser_fraction", 0.0) and not hasattr(model, "initialiser_only"):
        raise ValueError(f"trainer.initialiser_fraction={cfg.trainer.initialiser_fraction} needs a model with an "
                         f"initialiser (model=unrolled); this run's model is {model.kind}: set "
                         "trainer.initialiser_fraction=0")
    if cfg.get("evaluate") is not None:
        return _evaluate_checkpoint(cfg, ctx, geometry, model, Path(str(cfg.evaluate)))
    groups = parameter_groups(model, cfg.trainer.get("lr_ratios"))
    try:
        optimizer = instantiate(cfg.optim.optimizer)(groups)
    except (TypeError, ValueError) as err:    # torch's own checks (a negative or text lr) name no key
        raise ValueError(f"optim.optimizer: {err}") from None
    progress, history = Progress(), []

    resume_from = _checkpoint_to_resume(cfg, ckpt_dir)
    init = cfg.trainer.get("init_from")
    if resume_from is None and init is not None:
        _init_weights(load_checkpoint(Path(str(init)), map_location=ctx.device), model, Path(str(init)))
        if ctx.is_main:
            log.info("initialised the weights from %s", init)
    if resume_from is not None:
        state = load_checkpoint(resume_from, map_location=ctx.device)
        _check_compatible(state, model, resume_from)
        check_same_config(state.get("config"), cfg, run_dir)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        progress, history = Progress(**state["progress"]), list(state["history"])
        restore_rng(state["rng"])
        if ctx.is_main:
            log.info("resumed from %s: epoch %d, step %d", resume_from, progress.epoch, progress.global_step)
    if ctx.is_main:  # the run is accepted: now it may record its config
        save_hydra_record(cfg, run_dir)
    max_epochs = int(cfg.trainer.max_epochs)
    if progress.epoch >= max_epochs and metrics_path.exists():
        if ctx.is_main:
            log.info("run in %s is complete (%d epochs); metrics in %s", run_dir, progress.epoch, metrics_path)
        return json.loads(metrics_path.read_text()) if ctx.is_main else {}

    splits = build_splits(cfg, geometry, run_dir, ctx)
    batch_size = int(cfg.data.batch_size)
    sampler = D.ResumableSampler(splits.train, ctx.world_size, ctx.rank, seed=int(cfg.seed),
                                 block=getattr(splits.train, "scene_reuse", 1))
    loader = DataLoader(splits.train, batch_size=batch_size, sampler=sampler,
                        num_workers=int(cfg.data.num_workers), pin_memory=ctx.device.type == "cuda")
    steps_per_epoch = math.ceil(sampler.num_samples / batch_size)
    total_steps = steps_per_epoch * max_epochs
    warm = initialiser_steps(cfg, total_steps)
    net = DistributedDataParallel(model, device_ids=[ctx.device] if ctx.device.type == "cuda" else None,
                                  find_unused_parameters=bool(warm)) if ctx.distributed else model
    writers = _Writers(run_dir, progress.global_step, ctx.is_main and bool(cfg.trainer.tensorboard))
    every = int(cfg.trainer.checkpoint_every_n_steps)
    clip = float(cfg.trainer.gradient_clip_val or 0.0)
    eval_bs = int(cfg.eval.batch_size)
    show = ctx.is_main and bool(cfg.trainer.progress)
    measurement_only = cfg.trainer.get("loss", "supervised") == "measurement_only"
    if measurement_only:
        mo_loss = MeasurementOnlyLoss(LiftOperator(geometry), NoiseModel.from_dict(
            OmegaConf.to_container(cfg.noise, resolve=True)), OmegaConf.to_container(
            cfg.trainer.get("measurement") or {}, resolve=True), photons_per_unit=splits.photons_per_unit)
        ema = float(mo_loss.opts["ema"])
        teacher = make_teacher(model) if ema > 0 else None     # after init_from / resume loaded the weights
        if teacher is not None and resume_from is not None:
            if "teacher" not in state:
                raise CheckpointError(f"{resume_from} holds no mean teacher (trainer.measurement.ema={ema})")
            teacher.load_state_dict(state["teacher"])
    else:
        sup_loss = SupervisedLoss(LiftOperator(geometry), float(cfg.trainer.get("mc_weight", 0.0)),
                                  str(cfg.trainer.get("image_loss", "mse")),
                                  edge_weight=float(cfg.trainer.get("edge_weight", 0.0)),
                                  mc_metric=str(cfg.trainer.get("mc_metric", "data")),
                                  mc_eps=float(cfg.trainer.get("mc_eps", 0.01)))
        teacher = None

    def checkpoint(path: Path) -> None:
        save_checkpoint(path, {"model_config": model.config(), "model": model.state_dict(),
                               "optimizer": optimizer.state_dict(), "progress": asdict(progress),
                               "history": history, "rng": capture_rng(),
                               "config": OmegaConf.to_container(cfg, resolve=True),
                               **({} if teacher is None else {"teacher": teacher.state_dict()})})

    def diverged(what: str) -> TrainingDiverged:
        last = ckpt_dir / "last.ckpt"
        kept = f"the last good checkpoint {last} is kept" if last.exists() else "no checkpoint was written yet"
        return TrainingDiverged(f"{what} became NaN or Inf at epoch {progress.epoch + 1}, step "
                                f"{progress.global_step + 1}; training stopped and {kept}. Lower optim.optimizer.lr "
                                "or set trainer.gradient_clip_val")

    model.train()
    while progress.epoch < max_epochs:
        sampler.set_position(progress.epoch, progress.batch, batch_size)
        if bool(cfg.data.fresh_each_epoch) and hasattr(splits.train, "set_epoch"):
            splits.train.set_epoch(progress.epoch)
        bar = tqdm(total=steps_per_epoch, initial=progress.batch, disable=not show,
                   desc=f"epoch {progress.epoch + 1}/{max_epochs}", dynamic_ncols=True)
        epoch_start = mark = time.perf_counter()
        seen, lr = 0, phase_learning_rate(cfg, progress.global_step, total_steps)
        for y, x in loader:
            y, x = y.to(ctx.device, non_blocking=True), x.to(ctx.device, non_blocking=True)
            lr = phase_learning_rate(cfg, progress.global_step, total_steps)
            for group in optimizer.param_groups:
                group["lr"] = lr * group.get("lr_ratio", 1.0)
            if measurement_only:        # transforms and noise draws: a function of seed and step (resume)
                mo_loss.generator.manual_seed(int(cfg.seed) * 1_000_003 + progress.global_step)
            with model.initialiser_only() if progress.global_step < warm else nullcontext():
                loss = mo_loss(net, y, teacher)[0] if measurement_only else sup_loss(net(y), x)
            if not D.all_finite(loss, ctx):
                raise diverged("the training loss")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), clip if clip > 0 else math.inf)
            if not D.all_finite(grad_norm, ctx):
                raise diverged("the gradient")
            optimizer.step()
            if teacher is not None:
                ema_update(teacher, model, ema, progress.global_step)
            value = float(loss.detach())
            progress.batch += 1
            progress.global_step += 1
            progress.loss_sum += value
            seen += y.shape[0]
            bar.update()
            bar.set_postfix(loss=f"{value:.4g}", lr=f"{lr:.2g}", refresh=False)
            if progress.global_step % int(cfg.trainer.log_every_n_steps) == 0:
                writers.scalar("train/loss", value, progress.global_step)
            if every and progress.global_step % every == 0 and progress.batch < steps_per_epoch:
                now = time.perf_counter()
                progress.train_s, mark = progress.train_s + now - mark, now
                if ctx.is_main:
                    checkpoint(ckpt_dir / "last.ckpt")
        bar.close()
        now = time.perf_counter()
        elapsed, progress.train_s = now - epoch_start, progress.train_s + now - mark
        if ctx.is_main:
            val = validate(model, splits.val[0], splits.val[1], eval_bs, ctx.device)
            history.append({"epoch": progress.epoch + 1, "global_step": progress.global_step,
                            "train_loss": progress.loss_sum / max(progress.batch, 1), **val, "lr": lr,
                            "epoch_s": round(elapsed, 3), "images_per_s": round(seen * ctx.world_size / elapsed, 2)})
            log.info("epoch %d/%d: train loss %.4g, val PSNR %.2f dB, SSIM %.4f%s", progress.epoch + 1, max_epochs,
                     history[-1]["train_loss"], val["val_psnr"], val["val_ssim"], "" if splits.ground_truth
                     else f", data residual {val['val_loss']:.4f}")
        progress.epoch, progress.batch, progress.loss_sum = progress.epoch + 1, 0, 0.0
        if ctx.is_main:
            if measurement_only or val["val_psnr"] > progress.best_psnr:   # no truth to choose by
                progress.best_psnr = val["val_psnr"]
                checkpoint(ckpt_dir / "best.ckpt")
            checkpoint(ckpt_dir / "last.ckpt")
            writers.epoch(history)
        D.barrier(ctx)
    writers.close()
    if not ctx.is_main:
        return {}
    metrics = final_evaluation(cfg, geometry, load_model(ckpt_dir / "best.ckpt", map_location=ctx.device), splits,
                               ctx.device)
    metrics["config_hash"] = config_hash(OmegaConf.to_container(cfg, resolve=True))
    metrics["train"] = {"epochs": progress.epoch, "steps": progress.global_step, "train_s": round(progress.train_s, 2),
                        "best_val_psnr": progress.best_psnr if math.isfinite(progress.best_psnr) else None, "world_size": ctx.world_size,
                        "device": str(ctx.device)}
    atomic_write_text(metrics_path, json.dumps(metrics, indent=2))
    log.info("test split (%d frames), %s:%s", splits.test[0].shape[0], metrics_path, summary(metrics))
    return metrics


def _evaluate_checkpoint(cfg: DictConfig, ctx: D.DistContext, geometry: LiftGeometry, model: LiftModel,
                         path: Path) -> dict[str, Any]:
    """``evaluate=PATH``: :func:`final_evaluation` of that checkpoint (made for this run's camera)
    on this run's val / test splits, written to ``run_dir/metrics.json``; nothing trains."""
    if ctx.distributed:
        raise ValueError("evaluate=PATH runs in one process: start it with python, not torchrun")
    state = load_checkpoint(path, map_location=ctx.device)
    _check_compatible(state, model, path, same_model=False)
    run_dir = Path(str(cfg.run_dir))
    save_hydra_record(cfg, run_dir)
    splits = build_splits(cfg, geometry, run_dir, ctx)
    trained = model_from_checkpoint(state, path, map_location=ctx.device)
    metrics = {**final_evaluation(cfg, geometry, trained, splits, ctx.device), "evaluated": str(path),
               "config_hash": config_hash(OmegaConf.to_container(cfg, resolve=True))}
    atomic_write_text(run_dir / "metrics.json", json.dumps(metrics, indent=2))
    log.info("%s on the test split (%d frames), %s:%s", path, splits.test[0].shape[0], run_dir / "metrics.json",
             summary(metrics))
    return metrics


def final_evaluation(cfg: DictConfig, geometry: LiftGeometry, model: LiftModel, splits, device: torch.device) -> dict:
    """The trained ``model`` (the best checkpoint's, in eval mode on ``device``), FISTA-TV (weight
    tuned on validation) and FBP on the test split, with the missing-wedge error where the views
    leave a wedge, plus the bar-target resolution of each (see :mod:`lift_dl.train.evaluation`)."""
    ev = cfg.eval
    show = bool(cfg.trainer.progress)
    (y_val, x_val), (y_test, x_test) = splits.val, splits.test
    if not splits.ground_truth:
        return {model.kind: evaluate_residual(model, y_test, int(ev.batch_size), device, show),
                "ground_truth": False, "note": "measurements without images: no PSNR / SSIM and no tuned "
                "baselines; data_residual is |A f(y) - y| / |y| over all frames",
                "geometry_fingerprint": geometry.fingerprint(), "geometry": geometry.name,
                "image_size": geometry.image_size, "n_test": int(y_test.shape[0])}
    wedge = missing_wedge(geometry)
    op = LiftOperator(geometry)
    groups = _test_groups(cfg, splits, geometry)
    out: dict[str, Any] = {model.kind: evaluate_model(model, y_test, x_test, int(ev.batch_size), device, show,
                                                      wedge, groups)}
    if ev.baselines:
        k = min(int(ev.tune_frames), y_val.shape[0])
        weight, table = tune_fista(op, y_val[:k], x_val[:k], list(ev.fista_weights), int(ev.fista_max_iter),
                                   float(ev.fista_tol), show, extend=3)   # never an end of the grid
        out["fista"] = {**evaluate_fista(op, y_test, x_test, weight, int(ev.fista_max_iter), float(ev.fista_tol),
                                         int(ev.batch_size), show, wedge, groups), "tuning_psnr": table}
        out["fbp"] = evaluate_fbp(op, y_test, x_test, int(ev.batch_size), show, wedge, groups)
    widths = [int(w) for w in ev.bar_widths if int(w) <= geometry.image_size // 10]
    if widths:
        recons = {model.kind: lambda y: model(y.to(device))}
        if ev.baselines:
            recons["fista"] = lambda y: fista(op, y, reg="tv", weight=out["fista"]["weight"],
                                              max_iter=int(ev.fista_max_iter), tol=float(ev.fista_tol))[0]
            recons["fbp"] = lambda y: fbp(op, y)
        out["bar_resolution"] = {k: bar_resolution(f, op, widths) for k, f in recons.items()}
    out["geometry_fingerprint"] = geometry.fingerprint()
    out["geometry"] = geometry.name
    out["image_size"] = geometry.image_size
    out["n_test"] = int(y_test.shape[0])
    if groups is not None:
        out["test_split"] = {g: groups.count(g) for g in sorted(set(groups))}
    return out


def _test_groups(cfg: DictConfig, splits, geometry: LiftGeometry) -> list[str] | None:
    """The family of every test frame (:func:`split_groups`), from the file's labels and the
    source the file records (``splits.test_info``; read with ``data.allow_other_source``, it may
    not be the run's; the run's where the record cannot be built); None for a captured source
    (its labels name no family)."""
    if cfg.source.name == "captured":
        return None
    info = splits.test_info
    try:
        source = file_source(info)
    except (ValueError, TypeError, OSError):
        opts = OmegaConf.to_container(cfg.source, resolve=True)
        source = split_source(opts.pop("name"), opts, geometry.image_size, info.get("split"))
    ds = LiftDataset(splits.dir / "test.h5", geometry=geometry, with_labels=True)
    try:
        labels = ds.batch(range(len(ds)))[2]
    finally:
        ds.close()
    return split_groups(labels, source.class_names)


def summary(metrics: dict[str, Any]) -> str:
    """One line per method: PSNR, SSIM (frames with light), ms per frame (data residual without truth)."""
    rows = [f"{name:>6}: PSNR {m['psnr']:6.2f} dB  SSIM {m['ssim']:.4f}  {m['ms_per_frame']:8.2f} ms/frame"
            if "psnr" in m else f"{name:>6}: data residual {m['data_residual']:.4f}  {m['ms_per_frame']:8.2f} ms/frame"
            for name, m in metrics.items() if isinstance(m, dict) and ("psnr" in m or "data_residual" in m)]
    return "\n" + "\n".join(rows)
