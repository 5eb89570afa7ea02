"""Shared pytest fixtures."""
import pytest
import torch


@pytest.fixture
def one_thread():
    """One torch thread: fast on a shared 2-core machine, and the thread count bit-identical resume assumes."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
