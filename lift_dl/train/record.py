"""What a run was made with: its config hash, the keys two configs differ in, and the
run folder's ``.hydra/`` record, written only once the run has been accepted.

``configs/train.yaml`` sets ``hydra.output_subdir: null``, so Hydra no longer writes
``.hydra/`` before the task starts: a refused run (wrong resume, another config in
a finished run's folder) leaves the existing run's record as it was.
"""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ..files import atomic_write_text

log = logging.getLogger(__name__)
_NONE = object()

#: Keys that change where, how fast or how verbosely a run goes, not what it computes.
#: ``trainer.max_epochs`` may grow on resume (a longer schedule continues the run).
RUNTIME_KEYS = ("run_dir", "resume", "threads", "device", "trainer.progress", "trainer.tensorboard",
                "trainer.max_epochs", "trainer.checkpoint_every_n_steps", "trainer.log_every_n_steps",
                "data.dir", "data.allow_other_source", "data.num_workers", "data.gen_workers")


def flatten(d: Any, prefix: str = "", lists: bool = False) -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists kept whole; with ``lists``, a list of dicts
    is flattened too: ``{"a": [{"b": 1}]}`` -> ``{"a[0].b": 1}``)."""
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        if lists and isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                out.update(flatten(x, f"{prefix}{k}[{i}].", lists))
        else:
            out.update(flatten(v, f"{prefix}{k}.", lists) if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


def _result_keys(config: dict) -> dict[str, Any]:
    return {k: v for k, v in flatten(config).items() if k not in RUNTIME_KEYS}


def config_hash(config: dict) -> str:
    """16-hex hash of a resolved config's result-changing keys."""
    text = json.dumps(_result_keys(config), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def config_diff(old: dict, new: dict, defaults: dict | None = None) -> list[str]:
    """``["noise.photons 4 -> 64", ...]``: result-changing keys that differ. A key ``old`` lacks
    (it predates the key) is no difference where ``new`` holds its default (``defaults``, the flat
    ``{key: value}`` of :func:`default_values`)."""
    a, b, defaults = _result_keys(old), _result_keys(new), defaults or {}

    def was(k: str) -> str:
        if k in a:
            return repr(a[k])
        return f"unset (the saved config predates it; its default {defaults[k]!r})" if k in defaults \
            else "unset (the saved config predates it; it has no default)"

    def differs(k: str) -> bool:
        if k in a and k in b:
            return a[k] != b[k]
        return k in a or k not in defaults or defaults[k] != b[k]
    return [f"{k} {was(k)} -> {b[k]!r}" if k in b else f"{k} {a[k]!r} -> '<unset>'"
            for k in sorted(set(a) | set(b)) if differs(k)]


def group_choices() -> dict[str, str]:
    """The config groups the running Hydra app chose (``{"model": "lpd", ...}``), its experiment
    and Hydra's own groups left out; empty outside Hydra."""
    from hydra.core.hydra_config import HydraConfig
    if not HydraConfig.initialized():
        return {}
    return {g: c for g, c in HydraConfig.get().runtime.choices.items()
            if c is not None and g != "experiment" and not g.startswith("hydra")}


def default_values(keys: list[str]) -> dict[str, Any]:
    """``{key: value}`` of the flat ``keys`` in the ``train`` config of the configs' defaults:
    the run's config groups (:func:`group_choices`), no experiment and no overrides (a key
    without a default is left out)."""
    from omegaconf.errors import OmegaConfBaseException
    from ..configs import compose_config
    defaults = compose_config("train", [f"{g}={c}" for g, c in group_choices().items()])
    out = {}
    for k in keys:
        try:
            value = OmegaConf.select(defaults, k, default=_NONE)
        except (OmegaConfBaseException, ValueError):     # an interpolation that resolves in a running app only
            continue
        if value is not _NONE:
            out[k] = OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
    return out


def check_same_config(old: dict | None, cfg: DictConfig, run_dir: Path) -> None:
    """Refuse to continue or reuse the run in ``run_dir`` (made with ``old``) under another config.
    A key ``old`` lacks (added to the configs after the run started) is accepted, with a log
    line, where this config holds the key's default (:func:`default_values`)."""
    if old is None:
        return
    new = OmegaConf.to_container(cfg, resolve=True)
    added = sorted(set(_result_keys(new)) - set(_result_keys(old)))
    defaults = default_values(added) if added else {}
    diff = config_diff(old, new, defaults)
    if diff:
        shown = "; ".join(diff[:6]) + (f"; and {len(diff) - 6} more" if len(diff) > 6 else "")
        raise ValueError(f"{run_dir} holds a run made with another config ({shown}); give the run its own "
                         "folder (hydra.run.dir / hydra.sweep.dir) or repeat the run's own values")
    if added:
        log.info("%s was made before the config had %s: accepted, as this run holds the default%s (%s)", run_dir,
                 ", ".join(added), "s" if len(added) > 1 else "", ", ".join(f"{k}={defaults[k]!r}" for k in added))


def discard_if_empty(run_dir: str | Path) -> bool:
    """Remove ``run_dir`` if it holds nothing but empty ``*.log`` files: what Hydra makes before
    the task, so a refused run leaves no folder behind. Returns whether it was removed."""
    folder = Path(run_dir)
    try:
        entries = list(folder.iterdir())
        if not all(p.suffix == ".log" and p.is_file() and not p.is_symlink() and p.stat().st_size == 0
                   for p in entries):
            return False
        for p in entries:
            p.unlink()
        folder.rmdir()
    except OSError:                 # gone already (another rank), or not ours to remove: leave it
        return False
    return True


def save_hydra_record(cfg: DictConfig, run_dir: Path) -> None:
    """Write ``run_dir/.hydra/{config,hydra,overrides}.yaml`` as Hydra would (no-op outside Hydra)."""
    from hydra.core.hydra_config import HydraConfig
    if not HydraConfig.initialized():
        return
    hc = HydraConfig.get()
    folder = run_dir / ".hydra"
    atomic_write_text(folder / "config.yaml", OmegaConf.to_yaml(cfg))
    atomic_write_text(folder / "hydra.yaml", OmegaConf.to_yaml(OmegaConf.create({"hydra": hc})))
    atomic_write_text(folder / "overrides.yaml", OmegaConf.to_yaml(hc.overrides.task))
