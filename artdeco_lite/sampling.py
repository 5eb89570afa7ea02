"""DDIM sampling (Song et al. 2021) with classifier-free guidance, for any :class:`~artdeco_lite.guidance.Guidance`.

Used to *look at* what a prior has learned (what SDS will pull renders toward) and to test it. One DDIM step
from ``t`` to the previous timestep ``s`` (``abar`` = cumulative alpha product, ``eps`` the CFG estimate)::

    x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)
    sigma  = eta * sqrt((1 - abar_s) / (1 - abar_t)) * sqrt(1 - abar_t / abar_s)
    x_s    = sqrt(abar_s) x0_hat + sqrt(1 - abar_s - sigma^2) eps + sigma z,      z ~ N(0, I)

``eta = 0`` is the deterministic DDIM ODE sampler, ``eta = 1`` DDPM-like ancestral sampling. Timesteps are
evenly spaced from T-1 to 0 (999, 979, ..., 0 for 50 steps): starting at the last training step avoids the
train/sample mismatch of diffusers' "leading" spacing (Lin et al. 2024, "Common diffusion noise schedules and
sample steps are flawed"), and ending at t = 0 (sigma = 0.03) rather than "trailing" t = 19 (sigma = 0.13)
keeps fine detail: the last step returns the MMSE estimate ``x0_hat``, which averages away whatever
variation is smaller than the last noise level.
"""
from __future__ import annotations

from typing import Sequence

import torch

from .guidance import Guidance

__all__ = ["ddim_timesteps", "ddim_sample"]


def ddim_timesteps(num_train_steps: int, n_steps: int) -> torch.Tensor:
    """Decreasing DDIM timesteps from T-1 to 0, evenly spaced ("linspace"): ``round(linspace(T-1, 0, n))``. (n,) long."""
    if not 2 <= n_steps <= num_train_steps:
        raise ValueError(f"n_steps must be in [2, {num_train_steps}]; got {n_steps}")
    return torch.linspace(num_train_steps - 1, 0, n_steps, dtype=torch.float64).round().long()


@torch.no_grad()
def ddim_sample(guidance: Guidance, prompts: Sequence[str], c2w: torch.Tensor | None = None, n_steps: int = 50,
                guidance_scale: float = 5.0, generator: torch.Generator | None = None, eta: float = 0.0,
                clip_x0: bool = True, x_T: torch.Tensor | None = None) -> torch.Tensor:
    """Sample B groups of ``guidance.num_views`` images.

    Parameters
    ----------
    guidance : Guidance
        Any guidance model (toy prior, :class:`~artdeco_lite.guidance.GaussianGuidance`, ...).
    prompts : list of B str
        One prompt per group (``""`` = unconditional).
    c2w : (B * V, 4, 4) tensor or None
        Camera-to-world matrices, group-major (None for a camera-agnostic guidance).
    n_steps : int
        DDIM steps (50 is the usual choice).
    guidance_scale : float
        CFG scale s in ``eps_u + s (eps_c - eps_u)``; 1 = plain conditional sampling (one branch only).
    generator : torch.Generator, optional
        Seeds the initial noise and (for eta > 0) the per-step noise.
    eta : float
        0 = deterministic DDIM, 1 = DDPM-like.
    clip_x0 : bool
        Clamp ``x0_hat`` to the data range [-1, 1] at every step (standard for pixel-space models).
    x_T : (B * V, C, h, w) tensor, optional
        Starting noise (default: (B * V, 3, image_size, image_size) drawn from ``generator``; pass x_T
        for a model whose space is not 3-channel, e.g. a latent model).

    Returns
    -------
    (B * V, 3, h, w) images in [0, 1] (``guidance.decode_images`` of the final ``x0_hat``).
    """
    if isinstance(prompts, str) or len(prompts) == 0:
        raise ValueError("prompts must be a non-empty list of strings (one per group)")
    if eta < 0:
        raise ValueError(f"eta must be >= 0; got {eta}")
    v, size = guidance.num_views, guidance.image_size
    n = len(prompts) * v
    if c2w is not None and (c2w.dim() != 3 or c2w.shape != (n, 4, 4)):
        raise ValueError(f"c2w must be ({n}, 4, 4) for {len(prompts)} groups of {v} views; got {tuple(c2w.shape)}")
    cond = guidance.encode_prompt(list(prompts))
    cond = cond.repeat_interleave(v, dim=0)  # (N, ...) per image, group-major
    device = cond.device
    if x_T is None:
        x = torch.randn(n, 3, size, size, generator=generator).to(device)  # pixel space: 3 channels
    else:
        if x_T.shape[0] != n:
            raise ValueError(f"x_T must hold {n} images; got {tuple(x_T.shape)}")
        x = x_T.clone().to(device)
    abar = guidance.schedule.alphas_cumprod.to(device)
    ts = ddim_timesteps(guidance.schedule.num_steps, n_steps)
    c2w = None if c2w is None else c2w.to(device)
    for i, t in enumerate(ts.tolist()):
        tt = torch.full((n,), t, dtype=torch.long, device=device)
        if guidance_scale == 1.0:
            eps = guidance.predict_noise(x, tt, cond, c2w)
        else:
            eps = guidance.predict_noise_cfg(x, tt, cond, c2w, guidance_scale)[0]
        a_t = abar[t].to(x.dtype)
        a_s = abar[ts[i + 1]].to(x.dtype) if i + 1 < len(ts) else torch.ones((), dtype=x.dtype, device=device)
        x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip_x0:
            x0 = x0.clamp(-1.0, 1.0)
            eps = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()  # the noise consistent with the clipped x0
        sigma = eta * ((1 - a_s) / (1 - a_t) * (1 - a_t / a_s)).clamp(min=0).sqrt()
        x = a_s.sqrt() * x0 + (1 - a_s - sigma**2).clamp(min=0).sqrt() * eps
        if eta > 0 and i + 1 < len(ts):
            x = x + sigma * torch.randn(x.shape, generator=generator).to(device)
    return guidance.decode_images(x)
