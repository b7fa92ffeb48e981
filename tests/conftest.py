"""Every test starts from the same global random state, so its random inputs do not
depend on which tests ran before it (or on test order)."""
import contextlib
import random

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_global_rngs():
    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch at one intra-op thread for a module (``pytestmark`` of modules of many small ops):
    on a 2-core machine shared with other jobs they run much faster without intra-op threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@contextlib.contextmanager
def _crash_after_checkpoints(n: int):
    """The training loop writes its first n checkpoints, then dies (KeyboardInterrupt) right
    after the n-th; the body must raise it. Yields the global steps written, in order."""
    import lift_dl.train.loop as loop
    real, steps = loop.save_checkpoint, []

    def save_then_crash(path, state):
        real(path, state)
        steps.append(state["progress"]["global_step"])
        if len(steps) == n:
            raise KeyboardInterrupt

    loop.save_checkpoint = save_then_crash
    try:
        with pytest.raises(KeyboardInterrupt):
            yield steps
    finally:
        loop.save_checkpoint = real


@pytest.fixture
def crash_after_checkpoints():
    """``with crash_after_checkpoints(n) as steps: run(cfg)``: a run that dies after its n-th
    checkpoint write, for crash-then-resume tests."""
    return _crash_after_checkpoints
