import pytest
import torch as th

# Two torch threads collapse when anything else runs on a 2-core machine; tests use one.
th.set_num_threads(1)


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)
