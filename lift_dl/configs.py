"""The Hydra configs of the source checkout (``configs/``), composed as an entry point would."""
from __future__ import annotations

from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def compose_config(name: str, overrides: list[str]):
    """Config ``name`` (``train``, ``run``) with ``overrides``, as ``python train.py OVERRIDES``
    would compose it; inside a running Hydra app (``train.py``) from that app's search path."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return compose(config_name=name, overrides=overrides)
    if not (CONFIGS / f"{name}.yaml").is_file():
        raise ValueError(f"the Hydra configs are not at {CONFIGS}; run from a LIFT-DL source checkout")
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name=name, overrides=overrides)
