"""Whether the CPU cores a job asks for are free.

On a shared machine, torch's (and onnxruntime's) threads of one operation wait for each other
when another process holds a core: a 2-thread training step took 8x as long as a 1-thread step
at load 9 on 2 cores (README, "Capture DANN"). :func:`busy_cores_warning` says so before a
long job starts, so the user can pass ``threads=1``.
"""
from __future__ import annotations

import os


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def busy_cores_warning(threads: int, load: float | None = None, cores: int | None = None) -> str | None:
    """A warning when ``threads`` > 1 would share cores with other work, else ``None``.

    ``load``: the 1-minute load average (default: the system's now); ``cores``: the cores
    available (default :func:`available_cores`). It warns when the load leaves fewer than
    ``threads`` cores free, with one core of slack for the load average's lag and short jobs.
    """
    if threads <= 1:
        return None
    if load is None:
        try:
            load = os.getloadavg()[0]
        except OSError:  # no load average on this platform
            return None
    cores = available_cores() if cores is None else cores
    if load + threads <= cores + 1:
        return None
    return (f"{threads} threads asked for, but the load average is {load:.1f} on {cores} cores: "
            f"other processes hold the cores, and threads of one operation then wait for each other "
            f"(a 2-thread training step measured 8x slower than 1 thread at load 9 on 2 cores); "
            f"on a shared machine use 1 thread")


def passive_omp() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` for this process (OpenMP workers sleep after each parallel
    region instead of spinning) unless it is set already, and only while no OpenMP runtime is
    loaded (torch and numba read it when they load). True if it was set here.

    With torch, onnxruntime and numba's threads in one process, spinning workers hold the cores
    the others need: torch's depth stage ran 100x slower after a numba call without it
    (docs/lightfield.md, nb10)."""
    import sys
    if "OMP_WAIT_POLICY" in os.environ or any(m in sys.modules for m in ("torch", "numba", "onnxruntime")):
        return False
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return True
