"""The ``lift`` command: one entry, subcommands implemented in the library.

Each subcommand is ``"module:function"``; the function takes the remaining argv
list and returns an exit code. Imports are lazy so ``lift --help`` stays fast.
"""
from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "demo": ("lift_dl.demo:main", "run the main job on the embedded default"),
    "bench": ("lift_dl.bench:main", "benchmarks: operator | fista | inference | data | nlos | capture"),
    "check-stability": ("lift_dl.stability:main", "stiff and extreme cases, as a table"),
    "report": ("lift_dl.report.cli:main", "reports: error-runtime | ablation | captures | generalisation"),
    "reconstruct": ("lift_dl.infer.cli:main", "captures or frame files -> datacube (FISTA, FBP, ONNX, torch)"),
    "lenslets": ("lift_dl.lightfield.cli:lenslets_main", "lenslet arrangement: m1, m2, DOF or depth-sense, search"),
    "simulate": ("lift_dl.lightfield.simulate:main", "synthetic data with ground truth: light-field"),
    "depth": ("lift_dl.lightfield.cli:depth_main", "focal stack -> depth, confidence, all-in-focus (3D/4D .h5)"),
    "nlos": ("lift_dl.nlos.cli:main", "non-line-of-sight: simulate | reconstruct | sweep"),
    "run": ("lift_dl.scenes.cli:main", "one scene end to end: scene=planar|transient|volume|transient_volume|nlos|auto"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: lift <command> [args]\n\ncommands:")
        for name, (_, help_) in COMMANDS.items():
            print(f"  {name:<18}{help_}")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"lift: unknown command {name!r}; known: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module, func = COMMANDS[name][0].split(":")
    if name == "depth":           # torch, onnxruntime and numba threads in one process: before torch loads
        from .cores import passive_omp
        passive_omp()
    return int(getattr(importlib.import_module(module), func)(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
