"""Every test starts from the same global random state, so its random inputs do not
depend on which tests ran before it (or on test order)."""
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
