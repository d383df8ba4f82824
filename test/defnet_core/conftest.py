import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread_seeded():
    """The machine's cores are shared: one thread; and a fixed seed so every run sees the same init."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)
