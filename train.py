"""Train a DANN: ``python train.py experiment=quick`` (see configs/train.yaml).

Also under ``torchrun --standalone --nproc-per-node=K train.py ...`` (DDP).
"""
import sys

import hydra
from omegaconf import DictConfig

from lift_dl.train.distributed import hydra_overrides_for_rank


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> None:
    from lift_dl.train import run
    run(cfg)


if __name__ == "__main__":
    sys.argv += hydra_overrides_for_rank(sys.argv[1:])
    main()
