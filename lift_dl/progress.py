"""Progress bars that keep logs readable: tqdm on a terminal, a few lines off it.

When the bar's stream (stderr by default) is not a terminal (a log file, a pipe, a
batch job), tqdm would write every redraw as a line: a 5-minute training left a 200 kB
log. Off a terminal the bar here redraws at most every :data:`LOG_INTERVAL` seconds, so
a bar writes its first line, one line per interval and its last line.
"""
from __future__ import annotations

import sys

from tqdm.auto import tqdm as _tqdm

#: Seconds between progress lines when the output is not a terminal.
LOG_INTERVAL = 30.0


class tqdm(_tqdm):  # noqa: N801 - a drop-in for tqdm.tqdm
    """``tqdm.auto.tqdm`` with a long ``mininterval`` (and no ``maxinterval`` redraws)
    when its stream is not a terminal."""

    def __init__(self, *args, **kwargs):
        stream = kwargs.get("file") or sys.stderr
        if not getattr(stream, "isatty", lambda: False)():
            kwargs.setdefault("mininterval", LOG_INTERVAL)
            kwargs.setdefault("maxinterval", float("inf"))
            kwargs["dynamic_ncols"] = False
        super().__init__(*args, **kwargs)
