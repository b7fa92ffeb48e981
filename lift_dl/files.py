"""Atomic file writes: a temp file next to the target, then one rename.

An interrupted run leaves the last good file, never a truncated one. Temp files are
named ``.<name>.<pid>-<random>.tmp``: the next write of the same target removes those
whose process is gone (after kill -9), and a SIGTERM ends the process through
``SystemExit`` (when no other handler is installed), so the pending temp files are
removed on the way out.
"""
from __future__ import annotations

import csv
import io
import os
import re
import secrets
import signal
import sys
import threading
from pathlib import Path
from typing import Iterable, Mapping, Sequence


def _exit_on_sigterm(signum, frame):
    sys.exit(128 + signum)


def _cleanup_on_sigterm() -> None:
    """Let SIGTERM unwind the stack (finally blocks drop temp files) instead of killing outright."""
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _exit_on_sigterm)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(path) -> list[Path]:
    """Remove the temp files of ``path`` left by processes that no longer run; returns them."""
    path = Path(path)
    pattern = re.compile(re.escape(f".{path.name}.") + r"(\d+)-[0-9a-f]+\.tmp")
    removed = []
    if path.parent.is_dir():
        for tmp in path.parent.glob(f".{path.name}.*.tmp"):
            m = pattern.fullmatch(tmp.name)
            if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
                tmp.unlink(missing_ok=True)
                removed.append(tmp)
    return removed


def temp_path(path) -> Path:
    """A new empty temp file beside ``path`` with the usual file mode (0666 less the umask);
    stale temp files of ``path`` are removed first. The caller renames or removes it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; a file name is needed here")
    clean_stale(path)
    _cleanup_on_sigterm()
    while True:
        tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            return tmp
        except FileExistsError:
            continue


def atomic_write(path, write) -> Path:
    """Call ``write(binary_file)`` on a temp file next to ``path``, then rename it over ``path``."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda f: f.write(text.encode()))


def atomic_write_csv(path, rows: Iterable[Mapping], fields: Sequence[str], **options) -> Path:
    """Write ``rows`` (one dict a row) as CSV with the header ``fields`` to ``path`` atomically;
    ``options`` go to :class:`csv.DictWriter` (e.g. ``extrasaction="ignore"``)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), **options)
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def atomic_savefig(fig, path, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG atomically."""
    return atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))


class StagedWriter:
    """Context-manager protocol of a writer that fills a temp file: ``close()`` moves it
    into place on success, ``abort()`` drops it when the block raises."""

    def close(self):
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def open_hdf5(path):
    """An existing HDF5 file, opened for reading; a missing, truncated or corrupt file raises
    FileNotFoundError or ValueError naming it (one message for every reader)."""
    import h5py
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"{path} is not a readable HDF5 file (corrupt or truncated?): {err}") from None
