"""The toy prior's network: ``eps_theta(x_t, t, prompt, camera [, render kind, view])``, a small multi-view UNet.

Split out of :mod:`artdeco_lite.toy.toy_prior` (which wraps it in the :class:`~artdeco_lite.guidance.Guidance`
interface, saves and loads it). UNet layout (``channels = (32, 64, 96)``, 1.39M parameters)::

    3x32x32 -> conv -> Res(32) @32 -> down -> Res(64) @16 -> down -> Res(96) @8
            -> mid: Res(96) + Attn + Res(96) @8
            -> [cat skip] Res(96) + Attn @8 -> up, [cat skip], 1x1 fuse -> Res(64) @16
            -> up, [cat skip], 1x1 fuse -> Res(32) @32 -> conv -> eps (3x32x32)

Each residual block is FiLM-modulated (scale/shift) by ``emb = time + prompt + camera``.

**v2 (DEPARTURE: the prior sees geometry and the fine scale).** Two optional, zero-initialised terms of
``emb``, off in the v1 config the shipped prior was trained with (no new modules, so v1 weights predict exactly
as before):

* ``kinds = ("albedo", "normal")``: a learned **render-kind embedding** (Wonder3D's "domain switcher", RichDreamer's
  normal prior, at toy scale): one network, 3 channels, learns albedo renders and camera-space normal maps;
* ``view_condition = True``: an MLP on each view's (fovy, look-at x, y, z)
  (:func:`artdeco_lite.cameras.view_condition`), which MVDream's flattened c2w does not carry: the zoom-in groups.

Both start at zero, so a v2 network initialised from v1 weights predicts exactly what v1 does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..cameras import mvdream_camera_condition

__all__ = ["ToyPriorConfig", "ToyMVUNet", "RENDER_KINDS", "camera_condition", "timestep_embedding", "ResBlock",
           "MultiViewAttention", "TextEncoder"]

RENDER_KINDS = ("albedo", "normal")  # what a toy prior can learn: albedo renders, camera-space normal maps (v2)

@dataclass
class ToyPriorConfig:
    """Architecture of the toy prior (everything needed to rebuild it from a checkpoint)."""

    vocab_size: int = 64  # number of token ids incl. padding id 0 (set from the tokenizer)
    num_views: int = 4  # views per group attending to each other (MVDream: 4; single-view ablation: 1)
    image_size: int = 32  # square images, pixel space
    channels: tuple[int, int, int] = (32, 64, 96)  # widths at 32, 16, 8 pixels (128 at 8x8: ~1.5x slower)
    emb_dim: int = 128  # time / prompt / camera embedding width
    text_dim: int = 64  # token embedding width of the text encoder
    max_tokens: int = 8  # longest prompt (tokens); encode_prompt pads to exactly this length
    heads: int = 4  # attention heads (self- and cross-attention)
    groups: int = 8  # GroupNorm groups
    use_camera: bool = True  # camera conditioning (False = camera-agnostic, like Stable Diffusion)
    cross_attention: bool = True  # 8x8 features attend to the prompt tokens
    kinds: tuple[str, ...] = ("albedo",)  # v2: the render kinds learned, e.g. ("albedo", "normal"); with
    # more than one, a zero-initialised kind embedding is added to emb (v1 = albedo only, no such module)
    view_condition: bool = False  # v2: a zero-initialised MLP on (fovy, look-at) added to emb, for zoom-in groups

    def __post_init__(self):
        self.channels = tuple(int(c) for c in self.channels)
        if len(self.channels) != 3 or any(c % self.groups for c in self.channels):
            raise ValueError(f"channels must be 3 widths divisible by groups={self.groups}; got {self.channels}")
        if self.image_size % 4:
            raise ValueError(f"image_size must be divisible by 4; got {self.image_size}")
        if self.num_views < 1:
            raise ValueError(f"num_views must be >= 1; got {self.num_views}")
        self.kinds = tuple(self.kinds)
        if not self.kinds or len(set(self.kinds)) != len(self.kinds) or not set(self.kinds) <= set(RENDER_KINDS):
            raise ValueError(f"kinds must be distinct names from {RENDER_KINDS}; got {self.kinds}")



def camera_condition(c2w: torch.Tensor) -> torch.Tensor:
    """(N, 4, 4) camera-to-world -> (N, 16) MVDream camera condition (unit-normalised translation)."""
    if c2w.dim() != 3 or c2w.shape[1:] != (4, 4):
        raise ValueError(f"c2w must have shape (N, 4, 4); got {tuple(c2w.shape)}")
    # The one home of the mechanism is cameras.mvdream_camera_condition, which only reads `.c2w`.
    return mvdream_camera_condition(SimpleNamespace(c2w=c2w.float()))


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding of integer timesteps (N,) -> (N, dim) (DDPM / Transformer positional code)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.cos(), args.sin()], dim=-1)


class ResBlock(nn.Module):
    """GroupNorm-SiLU-conv x2 with FiLM (scale, shift) from the embedding and a residual path."""

    def __init__(self, cin: int, cout: int, emb_dim: int, groups: int):
        super().__init__()
        self.norm1, self.conv1 = nn.GroupNorm(groups, cin), nn.Conv2d(cin, cout, 3, padding=1)
        self.film = nn.Linear(emb_dim, 2 * cout)
        self.norm2, self.conv2 = nn.GroupNorm(groups, cout), nn.Conv2d(cout, cout, 3, padding=1)
        nn.init.zeros_(self.conv2.weight)  # each block starts as the identity (stable early training)
        nn.init.zeros_(self.conv2.bias)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:  # x (N, cin, h, w), emb (N, E)
        h = self.conv1(F.silu(self.norm1(x)))
        scale, shift = self.film(F.silu(emb))[:, :, None, None].chunk(2, dim=1)
        h = self.norm2(h) * (1 + scale) + shift
        return self.skip(x) + self.conv2(F.silu(h))


class MultiViewAttention(nn.Module):
    """MVDream's 3D self-attention over all views of a group, then cross-attention to the prompt tokens.

    Self-attention: ``(B*V, C, h, w) -> (B, V*h*w, C)``, so every pixel of every view attends to every
    pixel of all V views (V = 1: ordinary per-image self-attention). Positions carry a learned embedding
    shared by the views; which view is which comes from the camera embedding.
    """

    def __init__(self, channels: int, num_views: int, tokens: int, text_dim: int, heads: int, groups: int,
                 cross_attention: bool):
        super().__init__()
        self.v, self.heads = num_views, heads
        self.pos = nn.Parameter(torch.zeros(1, tokens, channels))
        self.norm = nn.GroupNorm(groups, channels)
        self.qkv, self.proj = nn.Linear(channels, 3 * channels), nn.Linear(channels, channels)
        self.cross = cross_attention
        if cross_attention:
            self.norm_x = nn.LayerNorm(channels)
            self.q, self.kv = nn.Linear(channels, channels), nn.Linear(text_dim, 2 * channels)
            self.proj_x = nn.Linear(channels, channels)
            nn.init.zeros_(self.proj_x.weight)
            nn.init.zeros_(self.proj_x.bias)
        nn.init.zeros_(self.proj.weight)  # residual branches start at zero
        nn.init.zeros_(self.proj.bias)

    def _split(self, x: torch.Tensor) -> torch.Tensor:  # (B, S, C) -> (B, heads, S, C / heads)
        return x.unflatten(-1, (self.heads, -1)).transpose(1, 2)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, ctx_mask: torch.Tensor) -> torch.Tensor:
        n, c, h, w = x.shape
        b = n // self.v
        tok = self.norm(x).flatten(2).transpose(1, 2) + self.pos  # (N, hw, C)
        q, k, v = self.qkv(tok.reshape(b, self.v * h * w, c)).chunk(3, dim=-1)  # (B, V*hw, C): 3D attention
        a = F.scaled_dot_product_attention(self._split(q), self._split(k), self._split(v))
        out = self.proj(a.transpose(1, 2).reshape(b, self.v * h * w, c)).reshape(n, h * w, c)  # (N, hw, C)
        if self.cross:  # per image: (N, hw, C) queries on the (N, L+1, D) prompt tokens
            k, v = self.kv(ctx).chunk(2, dim=-1)
            a = F.scaled_dot_product_attention(self._split(self.q(self.norm_x(tok + out))), self._split(k),
                                               self._split(v), attn_mask=ctx_mask[:, None, None, :])
            out = out + self.proj_x(a.transpose(1, 2).reshape(n, h * w, c))
        return x + out.transpose(1, 2).reshape(n, c, h, w)


class TextEncoder(nn.Module):
    """Token ids (N, L) (0 = padding) -> pooled prompt vector (N, D) and context tokens (N, L+1, D) + mask.

    A learned "register" token is prepended so that the all-padding null prompt still has one key to
    attend to; the null prompt's pooled vector is its own learned parameter (``null``), used by CFG.
    """

    def __init__(self, vocab_size: int, dim: int, max_tokens: int, heads: int):
        super().__init__()
        self.max_tokens = max_tokens
        self.embed = nn.Embedding(vocab_size, dim, padding_idx=0)
        self.pos = nn.Parameter(0.02 * torch.randn(1, max_tokens + 1, dim))
        self.register = nn.Parameter(0.02 * torch.randn(1, 1, dim))
        self.null = nn.Parameter(torch.zeros(dim))  # the null prompt's pooled embedding
        self.layer = nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout=0.0, batch_first=True, norm_first=True)
        self.norm = nn.LayerNorm(dim)

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n, length = ids.shape
        if length > self.max_tokens:
            raise ValueError(f"prompt has {length} tokens; this prior takes at most {self.max_tokens}")
        real = ids != 0  # (N, L)
        x = torch.cat([self.register.expand(n, -1, -1), self.embed(ids)], dim=1) + self.pos[:, : length + 1]
        keep = torch.cat([torch.ones(n, 1, dtype=torch.bool, device=ids.device), real], dim=1)  # (N, L+1)
        x = self.norm(self.layer(x, src_key_padding_mask=~keep))
        pooled = (x[:, 1:] * real[..., None]).sum(1) / real.sum(1, keepdim=True).clamp(min=1)
        pooled = torch.where(real.any(1, keepdim=True), pooled, self.null.expand(n, -1))
        return pooled, x, keep


class ToyMVUNet(nn.Module):
    """The denoiser ``eps_theta(x_t, t, prompt, camera)`` on N = B * num_views images, group-major."""

    def __init__(self, cfg: ToyPriorConfig):
        super().__init__()
        self.cfg = cfg
        c0, c1, c2 = cfg.channels
        e, g = cfg.emb_dim, cfg.groups
        self.time_mlp = nn.Sequential(nn.Linear(e, e), nn.SiLU(), nn.Linear(e, e))
        self.text = TextEncoder(cfg.vocab_size, cfg.text_dim, cfg.max_tokens, cfg.heads)
        self.text_proj = nn.Sequential(nn.Linear(cfg.text_dim, e), nn.SiLU(), nn.Linear(e, e))
        self.cam_mlp = nn.Sequential(nn.Linear(16, e), nn.SiLU(), nn.Linear(e, e)) if cfg.use_camera else None
        tokens = (cfg.image_size // 4) ** 2
        attn = lambda: MultiViewAttention(c2, cfg.num_views, tokens, cfg.text_dim, cfg.heads, g, cfg.cross_attention)
        self.stem = nn.Conv2d(3, c0, 3, padding=1)
        self.enc0, self.down0 = ResBlock(c0, c0, e, g), nn.Conv2d(c0, c0, 3, stride=2, padding=1)
        self.enc1, self.down1 = ResBlock(c0, c1, e, g), nn.Conv2d(c1, c1, 3, stride=2, padding=1)
        self.enc2 = ResBlock(c1, c2, e, g)
        self.mid1, self.attn_mid, self.mid2 = ResBlock(c2, c2, e, g), attn(), ResBlock(c2, c2, e, g)
        self.dec2, self.attn_dec = ResBlock(2 * c2, c2, e, g), attn()
        # skip connections: concatenate, then a cheap 1x1 fuse to the level's width (the 3x3 convs at 32x32
        # on concatenated channels would cost ~40% of the forward)
        self.fuse1, self.dec1 = nn.Conv2d(c2 + c1, c1, 1), ResBlock(c1, c1, e, g)
        self.fuse0, self.dec0 = nn.Conv2d(c1 + c0, c0, 1), ResBlock(c0, c0, e, g)
        self.out = nn.Sequential(nn.GroupNorm(g, c0), nn.SiLU(), nn.Conv2d(c0, 3, 3, padding=1))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)
        # v2 (created last, so the modules above initialise as v1's for a seed); both start at exactly zero
        self.kind_embed = nn.Embedding(len(cfg.kinds), e) if len(cfg.kinds) > 1 else None
        if self.kind_embed is not None:
            nn.init.zeros_(self.kind_embed.weight)
        self.view_mlp = nn.Sequential(nn.Linear(4, e), nn.SiLU(), nn.Linear(e, e)) if cfg.view_condition else None
        if self.view_mlp is not None:
            nn.init.zeros_(self.view_mlp[-1].weight)
            nn.init.zeros_(self.view_mlp[-1].bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, ids: torch.Tensor, cam: torch.Tensor | None = None,
                kind: torch.Tensor | None = None, view: torch.Tensor | None = None) -> torch.Tensor:
        """x (N, 3, S, S); t (N,) long; ids (N, L) token ids; cam (N, 16) or None; kind (N,) long indices into
        ``cfg.kinds`` (None = 0, albedo); view (N, 4) (fovy, look-at; v2 only) -> eps (N, 3, S, S)."""
        cfg = self.cfg
        n = x.shape[0]
        if x.dim() != 4 or x.shape[1:] != (3, cfg.image_size, cfg.image_size):
            raise ValueError(f"x must be (N, 3, {cfg.image_size}, {cfg.image_size}); got {tuple(x.shape)}")
        if n % cfg.num_views:
            raise ValueError(f"N = {n} images is not a whole number of {cfg.num_views}-view groups")
        if t.shape != (n,) or ids.dim() != 2 or ids.shape[0] != n:
            raise ValueError(f"need t (N,) and token ids (N, L) with N = {n}; got {tuple(t.shape)}, {tuple(ids.shape)}")
        x = x.contiguous(memory_format=torch.channels_last)  # ~1.3x faster oneDNN convolutions on CPU
        pooled, ctx, keep = self.text(ids)
        emb = self.time_mlp(timestep_embedding(t, cfg.emb_dim)) + self.text_proj(pooled)
        if self.cam_mlp is not None:
            if cam is None:
                raise ValueError("this toy prior is camera-conditioned: pass c2w (N, 4, 4)")
            emb = emb + self.cam_mlp(cam)
        emb = self._v2_embedding(emb, kind, view)
        h0 = self.enc0(self.stem(x), emb)  # (N, c0, 32, 32)
        h1 = self.enc1(self.down0(h0), emb)  # (N, c1, 16, 16)
        h2 = self.enc2(self.down1(h1), emb)  # (N, c2, 8, 8)
        h = self.mid2(self.attn_mid(self.mid1(h2, emb), ctx, keep), emb)
        h = self.attn_dec(self.dec2(torch.cat([h, h2], 1), emb), ctx, keep)
        up = lambda z: F.interpolate(z, scale_factor=2.0, mode="nearest")
        h = self.dec1(self.fuse1(torch.cat([up(h), h1], 1)), emb)  # (N, c1, 16, 16)
        h = self.dec0(self.fuse0(torch.cat([up(h), h0], 1)), emb)  # (N, c0, 32, 32)
        return self.out(h).contiguous()

    def _v2_embedding(self, emb: torch.Tensor, kind, view) -> torch.Tensor:
        """emb (N, E) + the render-kind embedding and the view MLP where the config has them (v1: emb itself)."""
        if self.kind_embed is not None:
            emb = emb + self.kind_embed(kind if kind is not None else torch.zeros(len(emb), dtype=torch.long,
                                                                                  device=emb.device))
        if self.view_mlp is not None:
            if view is None:
                raise ValueError("this toy prior has a view condition: pass view (N, 4) = (fovy, look-at)")
            emb = emb + self.view_mlp(view)
        return emb


