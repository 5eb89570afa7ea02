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


def _blur_albedo(albedo, sigma=2.0):
    """Gaussian blur (sigma in fine voxels, replicate padding) of a (K, K, K, 3) albedo -> (K, K, K, 3): the
    look of a blurry detailizer (the truth's colours without its sharp features)."""
    import torch.nn.functional as F

    r = int(3 * sigma)
    g = torch.exp(-torch.arange(-r, r + 1.0) ** 2 / (2 * sigma**2))
    t = torch.from_numpy(albedo).permute(3, 0, 1, 2)[:, None]
    for ax in range(3):
        pad = [0] * 6
        pad[2 * (2 - ax)] = pad[2 * (2 - ax) + 1] = r
        kernel = (g / g.sum()).view([1, 1] + [-1 if i == ax else 1 for i in range(3)])
        t = F.conv3d(F.pad(t, pad, mode="replicate"), kernel)
    return t[:, 0].permute(1, 2, 3, 0).numpy()


@pytest.fixture(scope="session")
def blur_albedo():
    """The function :func:`_blur_albedo` (albedo (K, K, K, 3), sigma) -> blurred albedo."""
    return _blur_albedo
