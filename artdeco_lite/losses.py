"""The losses of paper §3.2: multi-view SDS (Eq. (1)), the mask regulariser (Eq. (2)) and their sum (Eq. (3)).

Everything here talks to the prior only through :class:`artdeco_lite.guidance.Guidance`
(``schedule``, ``encode_images``, ``predict_noise_cfg``), so the toy prior, :class:`GaussianGuidance` and a
real MVDream adapter are interchangeable.

Three forms of SDS (:data:`SDS_FORMS`, chosen by :attr:`SDSConfig.form`), all with one diffusion time t per group
of ``guidance.num_views`` views (MVDream denoises the 4 views of a group jointly at one t), classifier-free
guidance (CFG) ``eps = eps_u + s (eps_c - eps_u)`` and the prior wrapped in ``torch.no_grad`` (it never receives
gradients). Every form takes the same arguments, ``(guidance, rgb, cond, c2w, cfg: SDSConfig, t_range, generator,
t)``; the defaults (CFG scale, rescale, ...) live in :class:`SDSConfig` only:

* :func:`sds_loss_eps` -- the classic DreamFusion / threestudio form: ``grad = w(t) (eps_hat - eps)``,
  ``target = (x - grad).detach()``, ``loss = 0.5 * sum((x - target)^2) / N``.
* :func:`sds_loss_ism` -- Interval Score Matching (LucidDreamer, Liang et al. 2024), a DEPARTURE, the toy
  preset's: x_t is reached by deterministic DDIM *inversion* of the render (unconditional prior), not by fresh
  noise, and ``grad = w(t) (eps_hat_cfg(x_t, t) - eps_null(x_s, s))`` with s = t - interval. The target then
  sharpens the texture the render already has instead of drawing a new random one every step.
* :func:`sds_loss_x0` -- the x0-reconstruction form of Eq. (1) (MVDream, official ART-DECO code):
  ``x0_hat = (x_t - sigma_t eps_hat) / alpha_t``, ``loss = 0.5 * sum((x - x0_hat.detach())^2) / N``.
  Since ``x_t = alpha_t x + sigma_t eps``, ``x - x0_hat = (sigma_t / alpha_t)(eps_hat - eps)``: this *is* SDS with
  ``w(t) = sigma_t / alpha_t`` (``weighting="sigma_over_alpha"``), up to ``recon_std_rescale``.

Normalisation: the official code divides the summed squares by ``latents.shape[0]`` = N, the number of
*images* (groups x views), so ``d loss / d x = grad / N``. We do the same.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .config_checks import check_types, fail, one_of
from .guidance import Guidance

__all__ = ["WEIGHTINGS", "SDS_FORMS", "MASK_TARGETS", "SDSConfig", "MaskLossConfig", "SDSOutput", "sample_timesteps",
           "sds_weight", "sds_loss_eps", "sds_loss_x0", "sds_loss_ism", "ddim_invert", "std_rescale", "sds_loss",
           "mask_loss", "total_loss"]

WEIGHTINGS = ("sds", "uniform", "fantasia3d", "sigma_over_alpha")
MASK_TARGETS = ("coarse", "structure_mask")


@dataclass
class SDSConfig:
    """The score-distillation loss (Eq. (1)); read by :func:`sds_loss`. Defaults = the official ART-DECO / MVDream
    code. The toy preset departs in ``form``, ``guidance_scale``, ``recon_std_rescale`` and ``t_range``
    (``artdeco_lite/configs/toy.json`` says why); ``normal_weight`` / ``normal_every`` (SDS on normal maps too) are
    off by default and set by ``configs/toy_v2.json``."""

    form: str = "x0"  # Eq. (1), x0-reconstruction (official); "eps" classic SDS; "ism" Interval Score Matching
    guidance_scale: float = 50.0  # CFG scale s (official MVDream: 50)
    weighting: str = "sds"  # w(t) of the eps form only (threestudio default 1 - abar_t); see :data:`WEIGHTINGS`
    recon_std_rescale: float = 0.5  # x0 and ism forms: blend r of the std-rescaled target (official 0.5, x0 form)
    t_range: tuple[float, float] | None = None  # t ~ U(t_min, t_max) every step; None = the official ramps
    # (t_min 0.98 -> 0.02, t_max 0.98 -> 0.5 over the first 16 % of the steps, :mod:`artdeco_lite.schedules`)
    ism_interval: float = 0.08  # ism only: s = t - 0.08 T (LucidDreamer delta_t = 80 of 1000)
    ism_inversion_steps: int = 2  # ism only: unconditional DDIM steps from the render to x_s (LucidDreamer <= 5)
    normal_weight: float = 0.0  # DEPARTURE, 0 = off = the paper, which distils albedo renders only: the
    # weight of a second SDS term, of the same form, on the camera-space normal map (render(normals=True)) with the
    # prior's "normal" kind (a prior that learned normal maps, the toy prior v2): an albedo render shows a groove
    # only where it changes the silhouette (0.5 % of the pixels for plank joints), a normal map on 17 %. Its
    # gradient reaches the density alone (normals depend on density only)
    normal_every: int = 1  # with normal_weight > 0: the normal term on the steps where step % normal_every == 0
    # (1 = every step; 2 = every other step, half its prior calls)

    def __post_init__(self):
        check_types(self, {"t_range": tuple}, optional=("t_range",))
        one_of(self, "form", SDS_FORMS)
        one_of(self, "weighting", WEIGHTINGS)
        if not self.guidance_scale >= 0:
            fail(self, "guidance_scale", "must be >= 0")
        if not 0.0 <= self.recon_std_rescale <= 1.0:
            fail(self, "recon_std_rescale", "must lie in [0, 1]")
        if self.t_range is not None:
            try:
                self.t_range = tuple(float(x) for x in self.t_range)
            except (TypeError, ValueError):
                fail(self, "t_range", "must be None or two numbers (t_min, t_max)")
            if len(self.t_range) != 2 or not 0.0 < self.t_range[0] <= self.t_range[1] < 1.0:
                fail(self, "t_range", "must be None or (t_min, t_max) with 0 < t_min <= t_max < 1")
        if not self.normal_weight >= 0:
            fail(self, "normal_weight", "must be >= 0 (0 = off: SDS on albedo renders only, the paper)")
        if self.normal_every < 1:
            fail(self, "normal_every", "must be a positive integer")
        if not 0.0 < self.ism_interval < 1.0 or self.ism_inversion_steps < 1:
            raise ValueError(f"SDSConfig.ism_interval must lie in (0, 1) and ism_inversion_steps be >= 1; got "
                             f"{self.ism_interval}, {self.ism_inversion_steps}")


@dataclass
class MaskLossConfig:
    """The mask regulariser (Eq. (2)) and its weight lambda_reg (Eq. (3)); read by the trainer. Defaults = the
    official code (the toy preset departs in all three, ``artdeco_lite/configs/toy.json``)."""

    lambda_reg_scale: float = 1.0  # lambda_reg(step) = scale * the official schedule (1e4 -> 10 in stage 1,
    # 1e3 -> 10 in stage 2); the Table 2 ablation varies it (0 = no mask loss)
    outside_weight: float = 1.0  # weight of Eq. (2)'s squared error where the opacity exceeds m_hat (growth
    # outside the coarse silhouette); carving keeps weight 1 (1 = the paper's symmetric Eq. (2))
    target: str = "structure_mask"  # m_hat rendered from the structure mask v_m (official) or from the
    # nearest-upsampled coarse voxels ("coarse", the paper text: "the rendered mask from the input coarse voxels")

    def __post_init__(self):
        check_types(self)
        one_of(self, "target", MASK_TARGETS)
        if not 0.0 <= self.lambda_reg_scale:
            fail(self, "lambda_reg_scale", "must be a finite number >= 0")
        if not self.outside_weight >= 0:
            fail(self, "outside_weight", "must be >= 0 (1 = the paper's symmetric Eq. (2))")


@dataclass
class SDSOutput:
    """What an SDS call returns (for the optimiser and for logging).

    Attributes
    ----------
    loss : Tensor, scalar
        Differentiable w.r.t. the rendered images; ``d loss / d x = grad / N``.
    t : Tensor (B,) long
        The diffusion time of each view group.
    grad : Tensor (N, C, h, w)
        The per-image SDS gradient in the prior's space (detached).
    grad_norm : float
        ``grad.norm()``, for logging.
    x0_hat : Tensor (N, C, h, w)
        The prior's (CFG) reconstruction of the clean images (detached), for previews.
    """

    loss: torch.Tensor
    t: torch.Tensor
    grad: torch.Tensor
    grad_norm: float
    x0_hat: torch.Tensor


def sample_timesteps(t_range: tuple[float, float], n_groups: int, num_steps: int,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """One integer t per view group, uniform on ``[int(t_min T), int(t_max T)]`` (threestudio's rule). -> (B,) long."""
    t_min, t_max = (float(v) for v in t_range)
    if not 0.0 <= t_min <= t_max <= 1.0:
        raise ValueError(f"t_range must satisfy 0 <= t_min <= t_max <= 1; got {t_range!r}")
    lo = min(int(t_min * num_steps), num_steps - 1)
    hi = min(int(t_max * num_steps), num_steps - 1)
    device = generator.device if generator is not None else "cpu"
    return torch.randint(lo, hi + 1, (n_groups,), generator=generator, device=device)


def sds_weight(weighting: str, guidance: Guidance, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """w(t), shaped to broadcast against ``like`` (N, C, h, w). t: (N,) long.

    ``"sds"`` 1 - abar_t = sigma_t^2 (threestudio default), ``"uniform"`` 1, ``"fantasia3d"`` sqrt(abar_t)(1 - abar_t),
    ``"sigma_over_alpha"`` sigma_t / alpha_t (what the x0 form implies).
    """
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {WEIGHTINGS}; got {weighting!r}")
    a, s = guidance.schedule.alpha_sigma(t, like=like)
    if weighting == "sds":
        return s**2
    if weighting == "uniform":
        return torch.ones_like(a)
    if weighting == "fantasia3d":
        return a * s**2
    return s / a


def _check_inputs(guidance: Guidance, rgb: torch.Tensor, cond: torch.Tensor, c2w):
    """Validate shapes; return (n_groups, cond broadcast to (N, ...))."""
    if not isinstance(rgb, torch.Tensor) or rgb.dim() != 4 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must be a (N, 3, H, W) tensor in [0, 1]; got {getattr(rgb, 'shape', type(rgb))}")
    n, v = rgb.shape[0], int(guidance.num_views)
    if n % v:
        raise ValueError(f"N = {n} rendered images is not a multiple of the prior's num_views = {v}")
    b = n // v
    if cond.shape[0] == n:
        cond_n = cond
    elif cond.shape[0] == 1:
        cond_n = cond.expand(n, *cond.shape[1:])
    elif cond.shape[0] == b:
        cond_n = cond.repeat_interleave(v, dim=0)
    else:
        raise ValueError(f"cond must have 1, B = {b} or N = {n} rows; got shape {tuple(cond.shape)}")
    if c2w is not None and tuple(c2w.shape) != (n, 4, 4):
        raise ValueError(f"c2w must be (N, 4, 4) = ({n}, 4, 4) or None; got {tuple(c2w.shape)}")
    return b, cond_n


def _prepare(guidance, rgb, cond, c2w, cfg: SDSConfig, t_range, generator, t):
    """Shared by every form: validate, encode, pick one t per view group.

    Returns x (N,C,h,w, differentiable), cond (N, ...), t (B,), t per image (N,).
    """
    b, cond_n = _check_inputs(guidance, rgb, cond, c2w)
    x = guidance.encode_images(rgb.float())  # (N, C, h, w) in the prior's space
    if t is None:
        t_range = t_range if t_range is not None else cfg.t_range
        if t_range is None:
            raise ValueError("SDS needs t_range = (t_min, t_max) (the schedule's at this step), SDSConfig.t_range "
                             "or fixed timesteps t")
        t = sample_timesteps(t_range, b, guidance.schedule.num_steps, generator)
    t = torch.as_tensor(t, dtype=torch.long).reshape(-1)
    if t.shape[0] != b:
        raise ValueError(f"t must have one entry per view group (B = {b}); got shape {tuple(t.shape)}")
    t_img = t.repeat_interleave(guidance.num_views).to(x.device)  # (N,) one t shared by a group's views
    return x, cond_n, t, t_img


def _denoise(guidance, rgb, cond, c2w, cfg: SDSConfig, t_range, generator, t):
    """Shared part of the x0 and eps forms: :func:`_prepare`, add fresh noise, run the prior with CFG (no grad).

    Returns x (N,C,h,w, differentiable), t (B,), t per image (N,), eps, x_t, eps_cfg, eps_text.
    """
    x, cond_n, t, t_img = _prepare(guidance, rgb, cond, c2w, cfg, t_range, generator, t)
    gen_device = generator.device if generator is not None else "cpu"
    with torch.no_grad():  # the prior is frozen: no graph through it, ever
        eps = torch.randn(x.shape, generator=generator, device=gen_device).to(x.device, x.dtype)
        x_t = guidance.schedule.add_noise(x.detach(), eps, t_img)
        eps_cfg, eps_text, _ = guidance.predict_noise_cfg(x_t, t_img, cond_n, c2w, cfg.guidance_scale)
    return x, t, t_img, eps, x_t, eps_cfg, eps_text


def _finish(x: torch.Tensor, target: torch.Tensor, t: torch.Tensor, x0_hat: torch.Tensor) -> SDSOutput:
    """loss = 0.5 * sum((x - target)^2) / N with a detached target, so d loss / d x = (x - target) / N."""
    target = torch.nan_to_num(target.detach())
    loss = 0.5 * ((x - target) ** 2).sum() / x.shape[0]
    grad = (x - target).detach()
    return SDSOutput(loss, t, grad, float(grad.norm()), x0_hat.detach())


def sds_loss_eps(guidance: Guidance, rgb: torch.Tensor, cond: torch.Tensor, c2w: torch.Tensor | None,
                 cfg: SDSConfig | None = None, t_range: tuple[float, float] | None = None,
                 generator: torch.Generator | None = None, t: torch.Tensor | None = None) -> SDSOutput:
    """Classic SDS (DreamFusion; threestudio): ``grad = w(t) (eps_hat_cfg - eps)``, w = ``cfg.weighting``.

    Parameters (the same for every form, :func:`sds_loss`)
    ----------
    guidance : Guidance
    rgb : Tensor (N, 3, H, W) in [0, 1]
        Rendered views, N = B * guidance.num_views, group-major; differentiable.
    cond : Tensor (N, ...), (B, ...) or (1, ...)
        ``guidance.encode_prompt`` output, broadcast to one row per image.
    c2w : Tensor (N, 4, 4) or None
        Camera-to-world matrices (for a camera-conditioned prior such as MVDream).
    cfg : SDSConfig, optional
        CFG scale, weighting, rescale, ISM settings (None: ``SDSConfig()``, the official values).
    t_range : (t_min, t_max), optional
        Fractions of the diffusion steps T; t is drawn uniformly per group (None: ``cfg.t_range``).
    generator : torch.Generator, optional
        Source of t and eps (for reproducible runs).
    t : Tensor (B,), optional
        Fixed timesteps instead of sampling (tests, teaching).
    """
    cfg = cfg if cfg is not None else SDSConfig()
    x, t, t_img, eps, x_t, eps_cfg, _ = _denoise(guidance, rgb, cond, c2w, cfg, t_range, generator, t)
    w = sds_weight(cfg.weighting, guidance, t_img, like=x)
    grad = torch.nan_to_num(w * (eps_cfg - eps))
    x0_hat = guidance.schedule.predict_x0(x_t, eps_cfg, t_img)
    return _finish(x, x.detach() - grad, t, x0_hat)


def sds_loss_x0(guidance: Guidance, rgb: torch.Tensor, cond: torch.Tensor, c2w: torch.Tensor | None,
                cfg: SDSConfig | None = None, t_range: tuple[float, float] | None = None,
                generator: torch.Generator | None = None, t: torch.Tensor | None = None) -> SDSOutput:
    """x0-reconstruction SDS, paper Eq. (1) / official code: ``loss = 0.5 * sum((x - x0_hat.detach())^2) / N``.

    ``x0_hat`` is reconstructed from the CFG noise estimate. With ``cfg.recon_std_rescale = r > 0`` it is replaced
    by ``r * x0_hat * std(x0_hat_text) / std(x0_hat) + (1 - r) * x0_hat``, the std taken over each view group
    (views, channels, pixels; ``x0_hat_text`` uses the text-only estimate). This tames the over-saturation that
    CFG 50 causes. With r = 0 the gradient is exactly SDS with ``w(t) = sigma_t / alpha_t``.

    Parameters are those of :func:`sds_loss_eps`.
    """
    cfg = cfg if cfg is not None else SDSConfig()
    x, t, t_img, eps, x_t, eps_cfg, eps_text = _denoise(guidance, rgb, cond, c2w, cfg, t_range, generator, t)
    sched = guidance.schedule
    x0_hat = sched.predict_x0(x_t, eps_cfg, t_img)  # (N, C, h, w)
    if cfg.recon_std_rescale > 0:
        x0_hat = std_rescale(x0_hat, sched.predict_x0(x_t, eps_text, t_img), int(guidance.num_views),
                             cfg.recon_std_rescale)
    return _finish(x, x0_hat, t, x0_hat)


def std_rescale(target: torch.Tensor, target_text: torch.Tensor, num_views: int, r: float) -> torch.Tensor:
    """``r * target * std(target_text) / std(target) + (1 - r) * target``, the std over each view group (views,
    channels, pixels). target, target_text (N, C, h, w): the CFG and the text-only targets. The official code's
    ``recon_std_rescale`` (MVDream), against CFG's over-saturation."""
    grouped = lambda z: z.reshape(-1, num_views * z[0].numel())  # noqa: E731  (B, V*C*h*w)
    factor = (grouped(target_text).std(dim=1) + 1e-8) / (grouped(target).std(dim=1) + 1e-8)  # (B,)
    factor = factor.repeat_interleave(num_views).view(-1, 1, 1, 1)
    return r * (target * factor) + (1.0 - r) * target


def ddim_invert(guidance: Guidance, x: torch.Tensor, t_from: torch.Tensor, t_to: torch.Tensor, null: torch.Tensor,
                c2w: torch.Tensor | None, n_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Deterministic DDIM inversion (eta = 0) from ``t_from`` up to ``t_to`` in ``n_steps`` equal steps with the
    unconditional prior. x (N, C, h, w) at t_from (N,) long; t_to (N,) >= t_from; null (N, ...) the null prompt.
    Returns (x at t_to, the last eps estimate (N, C, h, w)), both without a graph."""
    sched = guidance.schedule
    with torch.no_grad():
        eps = torch.zeros_like(x)
        for i in range(n_steps):
            a = t_from + (t_to - t_from) * i // n_steps
            b = t_from + (t_to - t_from) * (i + 1) // n_steps
            eps = guidance.predict_noise(x, a, null, c2w)
            x = sched.add_noise(sched.predict_x0(x, eps, a), eps, b)  # x_b = alpha_b x0_hat(x_a) + sigma_b eps
    return x, eps


def sds_loss_ism(guidance: Guidance, rgb: torch.Tensor, cond: torch.Tensor, c2w: torch.Tensor | None,
                 cfg: SDSConfig | None = None, t_range: tuple[float, float] | None = None,
                 generator: torch.Generator | None = None, t: torch.Tensor | None = None) -> SDSOutput:
    """Interval Score Matching (LucidDreamer, Liang et al. CVPR 2024, Eq. (13)); DEPARTURE from the paper's SDS.

    x_0 (the render) is inverted with unconditional DDIM to x_s (``cfg.ism_inversion_steps`` steps,
    s = t - ``cfg.ism_interval`` T), then one more inversion step gives x_t.
    ``grad = w(t) (eps_cfg(x_t, t) - eps_null(x_s, s))`` with ``w = sigma_t / alpha_t`` (the x0 form's weight, so the
    lr of the x0 form carries over). No fresh noise: two steps that see the same render see the same x_t, and the
    target does not re-draw a random texture phase. Costs ``ism_inversion_steps + 1`` unconditional prior calls on
    top of the CFG pair. ``cfg.recon_std_rescale`` is applied as in :func:`sds_loss_x0`, to the target
    ``x - grad`` (LucidDreamer has none). Parameters are those of :func:`sds_loss_eps`.
    """
    cfg = cfg if cfg is not None else SDSConfig()
    x, cond_n, t, t_img = _prepare(guidance, rgb, cond, c2w, cfg, t_range, generator, t)
    sched = guidance.schedule
    s_img = (t_img - int(round(cfg.ism_interval * sched.num_steps))).clamp(min=0)  # (N,) s = t - delta_t
    null = guidance.null_cond(cond_n.device)
    null = null.expand(x.shape[0], *null.shape[1:]) if null.shape[0] == 1 else null
    with torch.no_grad():
        x_s, _ = ddim_invert(guidance, x.detach(), torch.zeros_like(s_img), s_img, null, c2w, cfg.ism_inversion_steps)
        x_t, eps_s = ddim_invert(guidance, x_s, s_img, t_img, null, c2w, 1)  # eps_s = eps_null(x_s, s)
        eps_cfg, eps_text, _ = guidance.predict_noise_cfg(x_t, t_img, cond_n, c2w, cfg.guidance_scale)
        a, sg = sched.alpha_sigma(t_img, like=x)
        target = x.detach() - torch.nan_to_num((sg / a) * (eps_cfg - eps_s))
        if cfg.recon_std_rescale > 0:  # as in the x0 form: the text-only target's std per group
            target_text = x.detach() - torch.nan_to_num((sg / a) * (eps_text - eps_s))
            target = std_rescale(target, target_text, int(guidance.num_views), cfg.recon_std_rescale)
        x0_hat = sched.predict_x0(x_t, eps_cfg, t_img)
    return _finish(x, target, t, x0_hat)


SDS_FORMS = {"x0": sds_loss_x0, "eps": sds_loss_eps, "ism": sds_loss_ism}  # SDSConfig.form -> the loss


def sds_loss(guidance: Guidance, rgb: torch.Tensor, cond: torch.Tensor, c2w: torch.Tensor | None, cfg: SDSConfig,
             t_range: tuple[float, float] | None = None, generator: torch.Generator | None = None,
             t: torch.Tensor | None = None) -> SDSOutput:
    """L_SDS of Eq. (1) in the form ``cfg.form`` (:data:`SDS_FORMS`: "x0" official, "eps" classic, "ism"); the
    arguments are those of :func:`sds_loss_eps` (``t_range``: this step's, from the schedule, None =
    ``cfg.t_range``)."""
    if not isinstance(cfg, SDSConfig):
        raise TypeError(f"sds_loss takes an SDSConfig as cfg; got {type(cfg).__name__}")
    return SDS_FORMS[cfg.form](guidance, rgb, cond, c2w, cfg, t_range, generator, t)


def mask_loss(opacity: torch.Tensor, coarse_opacity: torch.Tensor, outside_weight: float = 1.0) -> torch.Tensor:
    """Eq. (2): ``L_reg = mean((m - m_hat)^2)`` between the rendered opacity of the detailed shape and that of the
    coarse voxels from the same cameras. Both (N, 1, H, W) (any equal shapes).

    ``outside_weight`` (:attr:`MaskLossConfig.outside_weight`; 1 = the paper): the weight of the pixels where
    ``m > m_hat``, i.e. material seen outside the coarse silhouette (growth); pixels where ``m < m_hat`` (carving)
    keep weight 1.
    """
    if opacity.shape != coarse_opacity.shape:
        raise ValueError(f"opacity {tuple(opacity.shape)} and coarse_opacity {tuple(coarse_opacity.shape)} "
                         "must have the same shape (render both from the same cameras at the same size)")
    if not outside_weight >= 0:
        raise ValueError(f"outside_weight must be >= 0; got {outside_weight!r}")
    err = opacity.float() - coarse_opacity.float().detach()
    return (torch.where(err > 0, float(outside_weight), 1.0) * err ** 2).mean()


def total_loss(l_sds: torch.Tensor, l_reg: torch.Tensor, lambda_reg: float) -> torch.Tensor:
    """Eq. (3): ``L = L_SDS + lambda_reg * L_reg``."""
    if not lambda_reg >= 0:
        raise ValueError(f"lambda_reg must be >= 0; got {lambda_reg!r}")
    return l_sds + lambda_reg * l_reg
