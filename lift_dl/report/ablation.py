"""Ablation report: one row per sweep job and method, plus tables and plots.

A sweep folder (``python train.py -m ... hydra.sweep.dir=DIR``) holds one folder
per job with ``.hydra/config.yaml`` (the composed config) and, when the job
finished, ``metrics.json``. Jobs without metrics are reported as ``failed``;
jobs that the sweep's ``multirun.yaml`` promises but that have no folder as
``missing``. Nothing is dropped silently.

``ablation.csv`` columns: job, n_views, angular_range, photons, image_size,
compression, method, psnr, ssim, ms_per_frame, status.
"""
from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import yaml

from ..geometry import LiftGeometry
from ..files import atomic_savefig, atomic_write_csv, atomic_write_text

METHODS = ("dann", "fista", "fbp")
LEARNED = ("dann", "lpd", "unrolled")   # a job reports the one learned model it trained (metrics.json key)
FIELDS = ("job", "n_views", "angular_range", "photons", "image_size", "compression", "method",
          "psnr", "ssim", "ms_per_frame", "status")


def angular_range_label(camera: dict, geometry: LiftGeometry) -> str:
    """'dove', 'rotN', 'full' (views spread over >= 170 deg) or 'limited'."""
    if camera.get("arrangement"):
        return str(camera["arrangement"])
    if camera.get("transform") == "dove":
        return "dove"
    if camera.get("rotations"):
        return f"rot{int(camera['rotations'])}"
    preset = camera.get("preset")
    if preset in ("lift7_limited", "lift7_full"):
        return preset.split("_")[1]
    if preset == "uniform" and camera.get("angle_range") is not None:
        lo, hi = camera["angle_range"]
        return "full" if hi - lo >= 180.0 - 1e-9 else "limited"
    angles = sorted(a % 180.0 for a in geometry.angles_deg)
    gaps = [b - a for a, b in zip(angles, angles[1:])] + [angles[0] + 180.0 - angles[-1]]
    # full: no gap much wider than that of n uniform views over 180 deg
    return "full" if len(angles) > 1 and max(gaps) <= 1.25 * 180.0 / len(angles) else "limited"


def _photons(cfg: dict):
    for path in (("data", "noise", "photons"), ("noise", "photons"), ("data", "photons")):
        node = cfg
        for key in path:
            node = node.get(key) if isinstance(node, dict) else None
        if node is not None:
            return node
    return None


def _expected_jobs(sweep: Path) -> int | None:
    """Job count promised by ``multirun.yaml`` (product of the swept values), if readable."""
    try:
        cfg = yaml.safe_load((sweep / "multirun.yaml").read_text())
        overrides = cfg["hydra"]["overrides"]["task"]
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None
    counts = [len(o.split("=", 1)[1].split(",")) for o in overrides if "=" in o and "," in o.split("=", 1)[1]
              and not o.split("=", 1)[1].startswith("[")]
    return math.prod(counts) if counts else None


def collect(sweep: str | Path) -> list[dict]:
    """Rows of FIELDS for every job folder of ``sweep``."""
    sweep = Path(sweep)
    if not sweep.is_dir():
        raise ValueError(f"sweep folder {sweep} {'is a file' if sweep.exists() else 'does not exist'}")
    jobs = sorted((p for p in sweep.iterdir() if (p / ".hydra" / "config.yaml").is_file()),
                  key=lambda p: (len(p.name), p.name))
    if not jobs:
        what = "is the folder of one run, not of a sweep" if (sweep / ".hydra" / "config.yaml").is_file() \
            else "holds no sweep jobs (no <job>/.hydra/config.yaml)"
        raise ValueError(f"{sweep} {what}; give the folder of a train.py -m run (its hydra.sweep.dir)")
    rows = []
    for job in jobs:
        try:
            cfg = yaml.safe_load((job / ".hydra" / "config.yaml").read_text())
        except yaml.YAMLError as err:
            raise ValueError(f"job {job.name}: {job / '.hydra' / 'config.yaml'} is malformed: "
                             f"{' '.join(str(err).split())}") from None
        if not isinstance(cfg, dict):
            raise ValueError(f"job {job.name}: {job / '.hydra' / 'config.yaml'} holds no config mapping")
        camera = dict(cfg.get("camera") or {})
        try:
            g = LiftGeometry.from_dict(camera)
            n_views, label, size = g.n_views, angular_range_label(camera, g), g.image_size
        except (ValueError, TypeError):
            n_views, label, size = None, "invalid camera", camera.get("image_size")
        base = dict(job=job.name, n_views=n_views, angular_range=label, photons=_photons(cfg),
                    image_size=size, compression=(size / n_views) if n_views and size else None)
        try:
            metrics = json.loads((job / "metrics.json").read_text())
        except (OSError, ValueError):
            metrics = {}
        learned = next((m for m in LEARNED if m in metrics), "dann")
        for m in (learned, *METHODS[1:]):
            r = metrics.get(m) if isinstance(metrics.get(m), dict) else None
            ok = r is not None and all(k in r for k in ("psnr", "ssim"))
            rows.append(dict(base, method=m, psnr=r.get("psnr") if ok else None,
                             ssim=r.get("ssim") if ok else None,
                             ms_per_frame=r.get("ms_per_frame") if ok else None,
                             status="complete" if ok else "failed"))
    expected = _expected_jobs(sweep)
    present = {j.name for j in jobs}
    for k in range(expected or 0):
        if str(k) not in present:
            rows += [dict(job=str(k), n_views=None, angular_range=None, photons=None, image_size=None,
                          compression=None, method=m, psnr=None, ssim=None, ms_per_frame=None,
                          status="missing") for m in METHODS]
    return rows


def _spread_ticks(values: list[int], min_gap: float = 0.13) -> list[int]:
    """Values at least ``min_gap`` decades apart (the first and last kept), for log-axis ticks."""
    kept: list[int] = []
    for v in values:
        if not kept or math.log10(v / kept[-1]) >= min_gap:
            kept.append(v)
    if values and kept[-1] != values[-1]:
        kept[-1] = values[-1]
    return kept


def write_ablation(rows: list[dict], output: str | Path) -> dict[str, Path]:
    """ablation.csv, ablation.md and ablation.png (plus ablation_photons.png when swept)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(output)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--output {out} is a file; the report needs a folder")
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "ablation.csv", "md": out / "ablation.md", "png": out / "ablation.png"}
    atomic_write_csv(paths["csv"], rows, FIELDS)

    def fmt(v, spec):
        return "" if v is None else format(v, spec)

    md = ["| job | views | range | photons | N/n | method | PSNR | SSIM | ms/frame | status |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['job']} | {r['n_views'] or ''} | {r['angular_range'] or ''} | "
           f"{'noiseless' if r['photons'] is None and r['status'] != 'missing' else r['photons'] or ''} | "
           f"{fmt(r['compression'], '.1f')} | {r['method']} | {fmt(r['psnr'], '.2f')} | "
           f"{fmt(r['ssim'], '.3f')} | {fmt(r['ms_per_frame'], '.2f')} | {r['status']} |" for r in rows]
    bad = sorted({r["job"] for r in rows if r["status"] != "complete"}, key=lambda j: (len(j), j))
    if bad:
        md += ["", f"Incomplete jobs: {', '.join(bad)}"]
    atomic_write_text(paths["md"], "\n".join(md) + "\n")

    done = [r for r in rows if r["status"] == "complete" and r["n_views"]]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    styles = {"dann": "o-", "lpd": "D-", "unrolled": "v-", "fista": "s--", "fbp": "^:"}
    colours = {"dann": "C0", "lpd": "C3", "unrolled": "C4", "fista": "C1", "fbp": "C2"}  # one colour per method,
    dashes = {"full": "-", "limited": "--", "dove": ":", "rot3": "-."}  # one line style per range
    for (method, label), group in itertools.groupby(
            sorted(done, key=lambda r: (r["method"], r["angular_range"], r["photons"] or 0, r["n_views"])),
            key=lambda r: (r["method"], r["angular_range"])):
        group = list(group)
        for ax, key in zip(axes, ("psnr", "ssim")):
            ax.plot([r["n_views"] for r in group], [r[key] for r in group], styles.get(method, "o-")[0],
                    linestyle=dashes.get(label, "-"), color=colours.get(method), label=f"{method}, {label}")
    ticks = _spread_ticks(sorted({r["n_views"] for r in done}))
    for ax, key in zip(axes, ("PSNR (dB)", "SSIM")):
        ax.set_xlabel("number of projections n")
        ax.set_ylabel(key)
        ax.grid(True, alpha=0.3)
        if done:
            ax.set_xscale("log")
            ax.set_xticks(ticks, [str(n) for n in ticks])
            ax.minorticks_off()
            top = ax.twiny()                     # the same positions labelled N / n
            top.set_xscale("log")
            top.set_xlim(ax.get_xlim())
            top.set_xticks(ticks, [f"{done[0]['image_size'] / n:.2g}" for n in ticks])
            top.minorticks_off()
            top.set_xlabel(f"compression factor N / n (N = {done[0]['image_size']})")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.06 * math.ceil(len(labels) / 6), 1, 1))
    atomic_savefig(fig, paths["png"])
    plt.close(fig)
    swept = sorted({r["photons"] for r in done if r["photons"] is not None})
    if len(swept) > 1:
        fig, ax = plt.subplots(figsize=(5.5, 4))
        for method in (*LEARNED, *METHODS[1:]):
            pts = sorted(((r["photons"], r["psnr"]) for r in done if r["method"] == method and r["photons"]),
                         key=lambda p: p[0])
            if pts:
                ax.plot(*zip(*pts), styles[method], label=method)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("photons per measurement pixel K")
        ax.set_ylabel("PSNR (dB)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths["photons_png"] = out / "ablation_photons.png"
        atomic_savefig(fig, paths["photons_png"])
        plt.close(fig)
    else:  # a photon plot of an earlier report would describe another sweep
        (out / "ablation_photons.png").unlink(missing_ok=True)
    return paths
