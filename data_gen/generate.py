"""Generate LIFT-DL dataset files: python data_gen/generate.py source=mix noise.photons=100 ...

Thin Hydra entry; the work is lift_dl.data.generate_splits (config keys documented there).
"""
import hydra
from omegaconf import DictConfig

from lift_dl.data import generate_splits


@hydra.main(version_base="1.3", config_path="../configs", config_name="data_gen")
def main(cfg: DictConfig) -> None:
    for split, path in generate_splits(cfg).items():
        print(f"{split}: {path}")


if __name__ == "__main__":
    main()
