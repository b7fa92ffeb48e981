"""Export a trained DANN to ONNX and verify it against eager torch.

    python export/export_onnx.py checkpoint=DIR/checkpoints/best.ckpt output=DIR/dann.onnx
        [layout=sinogram|sensor] [verify_data=DATA/test.h5] [frames=32] [atol=1e-4]

Bad settings end with one line and exit status 1 (:mod:`lift_dl.errors`).
"""
import json
import sys

import hydra
from omegaconf import DictConfig

from lift_dl.errors import user_errors
from lift_dl.export import export_checkpoint


@hydra.main(version_base="1.3", config_path="../configs", config_name="export")
def main(cfg: DictConfig) -> None:
    if not cfg.checkpoint or not cfg.output:
        sys.exit("export_onnx: give checkpoint=PATH/best.ckpt and output=PATH/dann.onnx")
    with user_errors("export_onnx"):
        record = export_checkpoint(cfg.checkpoint, cfg.output, layout=cfg.layout, data=cfg.verify_data,
                                   frames=cfg.frames, atol=cfg.atol)
    print(json.dumps({k: record[k] for k in ("path", "max_abs_diff", "frames", "lift_dl.fingerprint")}, indent=2))


if __name__ == "__main__":
    main()
