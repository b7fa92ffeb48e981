"""``lift run scene=SCENE input=... [calibration=...] [method=...] output=DIR [--dry-run]``."""
from __future__ import annotations

import sys

USAGE = __doc__.strip("`").replace("``", "") + """

Hydra overrides of configs/run.yaml; scenes: {scenes}.
  +stages.NAME=true|false   switch a stage on or off
  rows=a:b                  crop the capture to time rows a:b
  --dry-run                 print the plan (stages, shapes, estimated memory and time), run nothing
"""


def main(argv: list[str]) -> int:
    from hydra.errors import HydraException
    from ..errors import expected_errors, one_line
    from .run import format_plan, plan, prepare, run_scene, scene_names
    if any(a in ("-h", "--help") for a in argv):
        print(USAGE.format(scenes=", ".join(scene_names())))
        return 0
    dry = "--dry-run" in argv
    overrides = [a for a in argv if a != "--dry-run"]
    flags = [a for a in overrides if a.startswith("--")]
    try:
        if flags:
            raise ValueError(f"unknown option(s) {', '.join(flags)}; lift run takes key=value overrides "
                             "and --dry-run")
        cfg, why, info = prepare(overrides)
        if dry:
            print(format_plan(cfg, why, plan(cfg, info)))
            return 0
        if why:
            print(f"lift run: scene {cfg['scene_name']}: {why}", file=sys.stderr)
        record = run_scene(cfg, why)
    except (*expected_errors(), HydraException) as err:
        print(f"lift run: error: {one_line(err)}", file=sys.stderr)
        return 2
    ran = ", ".join(f"{s['name']} {s['seconds']:.1f} s" for s in record["stages"] if s["ran"])
    peak = max((s["peak_mb"] for s in record["stages"] if s["ran"]), default=0.0)
    print(f"lift run: scene {record['scene']}: {ran}; peak {peak:.0f} MB; wrote {cfg['output']}/run.json")
    return 0
