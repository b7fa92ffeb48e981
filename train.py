"""Train a DANN: ``python train.py experiment=quick`` (see configs/train.yaml).

Also under ``torchrun --standalone --nproc-per-node=K train.py ...`` (DDP). Expected errors
(bad config, dataset, resume, checkpoint or device) end with one line and exit status 1
(:mod:`lift_dl.errors`); ``HYDRA_FULL_ERROR=1`` shows their traceback. A refused run's folder is
removed when it holds nothing but the empty log Hydra made for it.
"""
import sys

import hydra
from omegaconf import DictConfig

from lift_dl.train.distributed import hydra_overrides_for_rank


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> None:
    from lift_dl.errors import user_errors
    from lift_dl.train import run
    from lift_dl.train.record import discard_if_empty
    with user_errors("train.py", on_error=lambda: discard_if_empty(cfg.run_dir)):
        run(cfg)


if __name__ == "__main__":
    sys.argv += hydra_overrides_for_rank(sys.argv[1:])
    main()
