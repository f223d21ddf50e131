"""A module-scoped fixture that runs torch on one CPU thread (restored afterwards).

On a CPU shared by many processes, torch's 2-thread intra-op pool spin-waits against the other
processes and small ops get ~100x slower (measured: a 2048 x 3 sine/cosine encoding took
0.22 s with 2 threads under load 14, 0.003 s with 1)."""

import pytest
import torch


@pytest.fixture(scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
