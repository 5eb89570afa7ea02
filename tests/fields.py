"""Analytic test fields shared by the ui tests (fieldviz, explore)."""
import numpy as np


def sphere(K: int = 32, r0: float = 0.6, slope: float = 100.0):
    """density = slope * (r0 - r) inside the sphere of radius r0 (0 outside), (K, K, K); albedo (K, K, K, 3) red
    for x > 0, blue else; and a coarse (K/4)^3 block around it (True inside [2, K/4 - 2))."""
    c = -1 + (np.arange(K) + 0.5) * 2 / K
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    d = np.clip(slope * (r0 - np.sqrt(X**2 + Y**2 + Z**2)), 0, None).astype(np.float32)
    a = np.zeros((K, K, K, 3), np.float32)
    a[X > 0], a[X <= 0] = (1, 0, 0), (0, 0, 1)
    coarse = np.zeros((K // 4,) * 3, bool)
    coarse[2:-2, 2:-2, 2:-2] = True
    return d, a, coarse
