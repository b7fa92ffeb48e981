"""Generate LIFT-DL dataset files: python data_gen/generate.py source=mix noise.photons=100 ...

Thin Hydra entry; the work is lift_dl.data.generate_splits (config keys documented there).
Bad settings or inputs end with a one-line error and exit status 1, nothing written.
"""
import hydra
from omegaconf import DictConfig

from lift_dl.data import generate_splits
from lift_dl.errors import user_errors


@hydra.main(version_base="1.3", config_path="../configs", config_name="data_gen")
def main(cfg: DictConfig) -> None:
    with user_errors("data_gen"):
        paths = generate_splits(cfg)
    for split, path in paths.items():
        print(f"{split}: {path}")


if __name__ == "__main__":
    main()
