"""Expected errors end an entry point with one line and exit status 1.

The project's validation raises ``ValueError`` (and its subclasses such as
``CheckpointError``) naming the key or file at fault; file-system problems are
``OSError``; OmegaConf raises its own errors for a bad key or interpolation. Those are what a user
can fix (with :class:`ExpectedError` for the few that are not ValueErrors), so the Hydra entry points (``train.py``, ``data_gen/generate.py``,
``export/export_onnx.py``) print them as ``<program>: error: <message>``. Anything
else is a bug and keeps its traceback, as does everything under ``HYDRA_FULL_ERROR=1``.
"""
from __future__ import annotations

import contextlib
import os
import sys
from typing import Callable


class ExpectedError(Exception):
    """Mixin for expected failures that are not ValueErrors (a diverged training, an
    export that fails its verification)."""


def expected_errors() -> tuple[type[BaseException], ...]:
    """The exception types a user caused."""
    from omegaconf.errors import OmegaConfBaseException
    return ValueError, OSError, OmegaConfBaseException, ExpectedError


def one_line(err: BaseException) -> str:
    """``err`` as one line (OmegaConf's multi-line messages joined)."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if isinstance(err, (ValueError, OSError)) else f"{type(err).__name__}: {text}"


@contextlib.contextmanager
def user_errors(program: str, on_error: Callable[[], None] | None = None):
    """Turn an expected error raised in the block into one line on stderr and ``exit(1)``.

    ``on_error`` runs first (e.g. removing the empty folder Hydra made for a refused run).
    Inside a Hydra multirun the error is re-raised (the launcher records the failed
    job); under ``HYDRA_FULL_ERROR=1`` too, with its traceback.
    """
    try:
        yield
    except expected_errors() as err:
        if on_error is not None:
            on_error()
        if os.environ.get("HYDRA_FULL_ERROR") == "1" or _in_multirun():
            raise
        print(f"{program}: error: {one_line(err)}", file=sys.stderr)
        sys.exit(1)


def _in_multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode
        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except ImportError:
        return False
