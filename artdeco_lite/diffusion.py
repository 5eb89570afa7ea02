"""The diffusion noise schedule shared by every guidance model (Stable Diffusion / MVDream / the toy prior).

Variance-preserving (VP) forward process, DDPM notation::

    x_t = alpha_t * x_0 + sigma_t * eps,   alpha_t = sqrt(abar_t),  sigma_t = sqrt(1 - abar_t)

with the ldm "linear" schedule: betas linear in *sqrt* space from 0.00085 to 0.012 over 1000 steps
(Stable Diffusion v1/v2 and MVDream use exactly this).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["NoiseSchedule", "ldm_linear_betas"]


def ldm_linear_betas(num_steps: int = 1000, beta_start: float = 0.00085, beta_end: float = 0.012) -> torch.Tensor:
    """ldm's "linear" schedule: ``betas = linspace(sqrt(beta_start), sqrt(beta_end), T) ** 2``. Shape (T,), float64."""
    if num_steps < 2:
        raise ValueError(f"num_steps must be >= 2; got {num_steps}")
    return torch.linspace(beta_start**0.5, beta_end**0.5, num_steps, dtype=torch.float64) ** 2


@dataclass
class NoiseSchedule:
    """A discrete VP noise schedule.

    Attributes
    ----------
    num_steps : int
        Number of training timesteps T (SD / MVDream: 1000).
    beta_start, beta_end : float
        Endpoints of the sqrt-linear beta ramp (SD / MVDream: 0.00085, 0.012).
    """

    num_steps: int = 1000  # T
    beta_start: float = 0.00085  # ldm "linear" schedule, sqrt space
    beta_end: float = 0.012

    def __post_init__(self) -> None:
        self.betas = ldm_linear_betas(self.num_steps, self.beta_start, self.beta_end)  # (T,) float64
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)  # abar_t, (T,) float64

    def alpha_sigma(self, t: torch.Tensor, like: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(alpha_t, sigma_t)`` for integer timesteps ``t`` (N,), shaped (N, 1, 1, 1) (or broadcastable to ``like``)."""
        t = torch.as_tensor(t, dtype=torch.long)
        if (t < 0).any() or (t >= self.num_steps).any():
            raise ValueError(f"timesteps must lie in [0, {self.num_steps - 1}]; got min {int(t.min())}, max {int(t.max())}")
        abar = self.alphas_cumprod.to(t.device)[t]
        dtype = like.dtype if like is not None else torch.float32
        ndim = like.dim() if like is not None else 4
        shape = (-1,) + (1,) * (ndim - 1)
        return abar.sqrt().to(dtype).view(shape), (1.0 - abar).sqrt().to(dtype).view(shape)

    def add_noise(self, x0: torch.Tensor, eps: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Forward process ``x_t = alpha_t x_0 + sigma_t eps``. x0, eps: (N, C, H, W); t: (N,)."""
        a, s = self.alpha_sigma(t.to(x0.device), like=x0)
        return a * x0 + s * eps

    def predict_x0(self, x_t: torch.Tensor, eps_hat: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Invert the forward process with a noise estimate: ``x0_hat = (x_t - sigma_t eps_hat) / alpha_t``."""
        a, s = self.alpha_sigma(t.to(x_t.device), like=x_t)
        return (x_t - s * eps_hat) / a
