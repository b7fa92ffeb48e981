"""The projection ablation end to end on tiny data: sweep -> one job folder each -> report."""
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lift_dl.cli import main as lift

ROOT = Path(__file__).resolve().parents[1]


def sweep(dir_: Path) -> None:
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    subprocess.run([sys.executable, "train.py", "-m", "experiment=ablation_projections_smoke",
                    f"hydra.sweep.dir={dir_}"], cwd=ROOT, env=env, check=True, capture_output=True, timeout=900)


@pytest.mark.slow
def test_projection_ablation_smoke(tmp_path):
    sweep_dir = tmp_path / "sweep"
    sweep(sweep_dir)
    out = tmp_path / "report"
    assert lift(["report", "ablation", str(sweep_dir), "--output", str(out)]) == 0
    rows = list(csv.DictReader((out / "ablation.csv").open()))
    assert len(rows) == 18 and all(r["status"] == "complete" for r in rows)
    psnr = {(int(r["n_views"]), r["angular_range"], r["method"]): float(r["psnr"]) for r in rows}
    for method in ("fista", "fbp"):
        for arm in ("limited", "full"):
            assert psnr[(3, arm, method)] < psnr[(7, arm, method)] < psnr[(14, arm, method)] + 0.5, (method, arm)
    for n in (7, 14):  # the limited view costs FISTA at equal view count
        assert psnr[(n, "full", "fista")] > psnr[(n, "limited", "fista")] + 1.0
    assert (out / "ablation.png").stat().st_size > 10_000

    # a re-run skips the finished jobs: their metrics stay as they were
    stamps = {p: p.stat().st_mtime_ns for p in sweep_dir.glob("*/metrics.json")}
    sweep(sweep_dir)
    assert {p: p.stat().st_mtime_ns for p in sweep_dir.glob("*/metrics.json")} == stamps
