import csv
import json

import yaml

from lift_dl.cli import main as lift
from lift_dl.report.ablation import collect


def fake_job(root, name, camera, photons, metrics):
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"camera": camera, "data": {"noise": {"photons": photons}}}))
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics))


def metrics(psnr):
    return {m: {"psnr": psnr + d, "ssim": 0.5 + d / 100, "ms_per_frame": 1.0} for m, d in
            (("dann", 3.0), ("fista", 0.0), ("fbp", -3.0))}


def test_collect_lists_every_job_and_marks_failures(tmp_path):
    sweep = tmp_path / "sweep"
    for i, (n, rng) in enumerate([(3, [-45, 45]), (7, [-45, 45]), (3, [0, 180]), (7, [0, 180])]):
        cam = {"preset": "uniform", "image_size": 32, "n_views": n, "angle_range": rng}
        fake_job(sweep, str(i), cam, 100, metrics(20 + n) if i != 2 else None)
    (sweep / "multirun.yaml").write_text(yaml.safe_dump(
        {"hydra": {"overrides": {"task": ["camera.n_views=3,7", "camera.angle_range=[-45,45],[0,180]",
                                           "experiment=ablation"]}}}))
    rows = collect(sweep)
    by_job = {(r["job"], r["method"]): r for r in rows}
    assert by_job[("0", "dann")]["n_views"] == 3 and by_job[("0", "dann")]["angular_range"] == "limited"
    assert by_job[("3", "fista")]["angular_range"] == "full" and by_job[("3", "fista")]["psnr"] == 27
    assert by_job[("2", "fbp")]["status"] == "failed" and by_job[("2", "fbp")]["psnr"] is None
    assert by_job[("1", "dann")]["compression"] == 32 / 7
    out = tmp_path / "out"
    assert lift(["report", "ablation", str(sweep), "--output", str(out)]) == 0
    table = list(csv.DictReader((out / "ablation.csv").open()))
    assert len(table) == 12
    assert {"n_views", "angular_range", "photons", "method", "psnr", "ssim", "status"} <= set(table[0])
    assert (out / "ablation.png").stat().st_size > 1000
    assert "Incomplete jobs: 2" in (out / "ablation.md").read_text()


def test_missing_jobs_from_multirun(tmp_path):
    sweep = tmp_path / "sweep"
    fake_job(sweep, "0", {"preset": "lift7_limited", "image_size": 32}, 4, metrics(20))
    fake_job(sweep, "1", {"preset": "lift7_limited", "image_size": 32}, 64, metrics(25))
    (sweep / "multirun.yaml").write_text(yaml.safe_dump(
        {"hydra": {"overrides": {"task": ["data.noise.photons=4,64,256"]}}}))
    rows = collect(sweep)
    assert [r["status"] for r in rows if r["job"] == "2"] == ["missing"] * 3
    out = tmp_path / "out"
    from lift_dl.report.ablation import write_ablation
    paths = write_ablation(rows, out)
    assert paths["photons_png"].exists()
