"""The toy judge: a small CNN that scores renders for evaluation (the CLIP-score / Render-FID analogues).

The paper evaluates with CLIP ViT-L/14 (CLIP score) and Inception features (Render-FID against Stable
Diffusion samples; supplementary "Evaluation metrics"). Neither can run here, and neither knows the toy
world's styles, so artdeco-lite trains an *independent* judge on single toy-world renders
(``scripts/train_judge.py``). It is never used to train the detailizer (that would let it be gamed).

* :func:`style_score` -- CLIP-score analogue: ``100 * mean_i p_judge(style(prompt) | image_i)``, in [0, 100]
  (chance = 100 / 11). Like the paper's score it averages over views of the generated shape; unlike
  CLIP's cosine it is a calibrated probability, and it only reads the prompt's style (the judge also
  predicts the category, see :func:`classify`).
* :func:`render_fid` -- Render-FID analogue: the Fréchet distance between Gaussians fitted to the judge's
  penultimate features (:func:`judge_features`, D = 128) of two image sets (e.g. detailizer renders vs
  toy-world renders of the same prompt), as FID does with Inception pool features.

Images of any size are area-resized to 32x32; any background colour is fine (trained with random ones).

The judge's style head has :data:`JUDGE_CLASSES`: the 8 prompt styles, the judge-only palette twins
(:data:`artdeco_lite.toy.styles.DISTRACTOR_STYLES`: "tiled" has brick's colours, "mottled" striped's) and
"untextured" (flat mean-colour and blurred renders, made on the fly in training). So palette alone does
not win a style's probability: a render must show the style's texture (why: a first judge trained on the
8 styles with 8 palettes alone gave 99.4 to a flat brown chair for "wooden").
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..checkpointing import atomic_torch_save  # never a partial file (temporary file + os.replace)
from ..metrics import gaussian_blur
from ..paths import data_path, missing_data_error
from .shapes import CATEGORIES
from .styles import ALL_STYLES
from .text import parse_prompt

__all__ = ["JudgeConfig", "JudgeNet", "JUDGE_PATH", "JUDGE_CLASSES", "UNTEXTURED", "load_judge", "save_judge",
           "classify", "judge_features", "style_score", "render_fid", "frechet_distance", "prepare_images", "flat_views",
           "blurred_views"]

JUDGE_PATH = data_path("judge", "judge.pt")  # artdeco_lite.paths (ARTDECO_DATA_DIR overrides)
UNTEXTURED = "untextured"  # the negative class: flat mean-colour and blurred renders
JUDGE_CLASSES: tuple[str, ...] = ALL_STYLES + (UNTEXTURED,)  # the style head's classes, in order


@dataclass
class JudgeConfig:
    widths: tuple = (16, 32, 64)  # conv widths at 32, 16, 8 pixels (two 3x3 convs each, then 2x2 pooling)
    feature_dim: int = 128  # penultimate feature size (the Render-FID features)
    image_size: int = 32  # input side; larger/smaller images are area-resized
    n_styles: int = len(JUDGE_CLASSES)  # style head (prompt styles, palette twins, untextured)
    n_categories: int = len(CATEGORIES)  # category head


class JudgeNet(nn.Module):
    """(N, 3, 32, 32) in [0, 1] -> features (N, D), style logits (N, n_styles) over :data:`JUDGE_CLASSES`,
    category logits (N, n_cat)."""

    def __init__(self, cfg: JudgeConfig = JudgeConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        layers, c_in = [], 3
        for w in cfg.widths:
            layers += [nn.Conv2d(c_in, w, 3, padding=1), nn.BatchNorm2d(w), nn.ReLU(inplace=True),
                       nn.Conv2d(w, w, 3, padding=1), nn.BatchNorm2d(w), nn.ReLU(inplace=True), nn.MaxPool2d(2)]
            c_in = w
        self.body = nn.Sequential(*layers)
        self.proj = nn.Sequential(nn.Linear(c_in, cfg.feature_dim), nn.ReLU(inplace=True))
        self.style_head = nn.Linear(cfg.feature_dim, cfg.n_styles)
        self.category_head = nn.Linear(cfg.feature_dim, cfg.n_categories)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        h = self.body(x * 2.0 - 1.0)  # (N, C, 4, 4)
        return self.proj(h.mean(dim=(2, 3)))  # global average pool -> (N, D)

    def forward(self, x: torch.Tensor):
        f = self.features(x)
        return f, self.style_head(f), self.category_head(f)


_CACHE: dict = {}


def load_judge(path=None) -> JudgeNet:
    """The shipped judge (``data/judge/judge.pt``) in eval mode, cached. Raises FileNotFoundError if absent."""
    p = Path(path) if path is not None else JUDGE_PATH
    key = str(p.resolve())
    if key not in _CACHE:
        if not p.exists():
            hint = "train them with `python scripts/train_judge.py` (needs `python scripts/make_toy_world.py`)"
            if path is None:
                raise missing_data_error(p, "judge/judge.pt", hint)
            raise FileNotFoundError(f"no judge weights at {p}; {hint}")
        ck = torch.load(p, map_location="cpu", weights_only=True)
        cfg = ck["config"]
        net = JudgeNet(JudgeConfig(**{**cfg, "widths": tuple(cfg["widths"])}))
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ck["state_dict"].items()})
        if list(ck["styles"]) != list(JUDGE_CLASSES) or list(ck["categories"]) != list(CATEGORIES):
            raise ValueError(f"judge at {p} was trained for styles {ck['styles']} / categories "
                             f"{ck['categories']}; this package has {JUDGE_CLASSES} / {CATEGORIES}: retrain it")
        net.meta = ck.get("meta", {})
        _CACHE[key] = net.eval()
    return _CACHE[key]


def save_judge(net: JudgeNet, path, meta: dict | None = None) -> Path:
    """Write weights (float16, to keep the file small) + config + label names."""
    sd = {k: v.half() if v.is_floating_point() else v for k, v in net.state_dict().items()}
    cfg = asdict(net.cfg)
    cfg["widths"] = list(cfg["widths"])
    return atomic_torch_save({"state_dict": sd, "config": cfg, "styles": list(JUDGE_CLASSES),
                              "categories": list(CATEGORIES), "meta": meta or {}}, path)


def prepare_images(images, size: int = 32) -> torch.Tensor:
    """(N, 3, H, W) float in [0, 1] (torch or numpy; or uint8 (N, H, W, 3)) -> (N, 3, size, size) float."""
    x = torch.as_tensor(np.asarray(images) if not isinstance(images, torch.Tensor) else images)
    if x.dtype == torch.uint8:
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"uint8 images must be (N, H, W, 3); got {tuple(x.shape)}")
        x = x.permute(0, 3, 1, 2).float() / 255.0
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"images must be (N, 3, H, W) in [0, 1]; got shape {tuple(x.shape)}")
    x = x.detach().float().cpu()
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="area")
    return x.clamp(0.0, 1.0)


def flat_views(fg: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Untextured negative: each view's mean colour on its silhouette. Premultiplied views fg (N, 3, S, S) and
    alpha (N, 1, S, S) -> premultiplied (N, 3, S, S) (composite with ``+ (1 - alpha) * background``)."""
    return fg.sum((2, 3), keepdim=True) / alpha.sum((2, 3), keepdim=True).clamp(min=1e-3) * alpha


def blurred_views(fg: torch.Tensor, alpha: torch.Tensor, sigma) -> torch.Tensor:
    """Untextured negative: the colour blurred inside the sharp silhouette (normalised Gaussian blur, sigma px:
    a float or one per view (N,)). Same layout as :func:`flat_views`."""
    sig = torch.as_tensor(sigma, dtype=torch.float32).expand(len(fg))
    out = torch.empty_like(fg)
    for i, s in enumerate(sig.tolist()):  # one sigma per view (cheap at 32 px)
        f, a = fg[i:i + 1], alpha[i:i + 1]
        colour = torch.cat([gaussian_blur(f[:, c:c + 1], s) for c in range(3)], 1) / gaussian_blur(a, s).clamp(min=1e-3)
        out[i] = (colour.clamp(0, 1) * a)[0]
    return out


@torch.no_grad()
def classify(images, judge: JudgeNet | None = None) -> dict:
    """Judge's probabilities: ``{"style": (N, len(JUDGE_CLASSES)), "category": (N, n_categories)}`` (torch, rows
    sum to 1)."""
    net = judge if judge is not None else load_judge()
    _, ls, lc = net(prepare_images(images, net.cfg.image_size))
    return {"style": ls.softmax(-1), "category": lc.softmax(-1)}


@torch.no_grad()
def judge_features(images, judge: JudgeNet | None = None) -> torch.Tensor:
    """Penultimate judge features (N, D) of images (N, 3, H, W) in [0, 1]: the Render-FID feature space."""
    net = judge if judge is not None else load_judge()
    return net.features(prepare_images(images, net.cfg.image_size))


def style_score(images, prompt: str, judge: JudgeNet | None = None) -> float:
    """CLIP-score analogue: ``100 * mean_i p(style of prompt | image_i)`` over the N views, in [0, 100].

    images : (N, 3, H, W) in [0, 1] -- e.g. the 4 canonical views of one detailized shape.
    prompt : e.g. "a wooden chair" (synonyms accepted; only the style is scored).
    """
    style, _ = parse_prompt(prompt)
    p = classify(images, judge)["style"][:, JUDGE_CLASSES.index(style)]
    return float(100.0 * p.mean())


def frechet_distance(fa: np.ndarray, fb: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to feature sets (Na, D) and (Nb, D) (FID's formula):
    ``|mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a^(1/2) S_b S_a^(1/2))^(1/2))``, via symmetric eigendecompositions."""
    fa, fb = np.asarray(fa, np.float64), np.asarray(fb, np.float64)
    if fa.ndim != 2 or fb.ndim != 2 or fa.shape[1] != fb.shape[1] or min(len(fa), len(fb)) < 2:
        raise ValueError(f"need two (N, D) feature sets with the same D and N >= 2; got {fa.shape}, {fb.shape}")

    def psd_sqrt(m):
        w, v = np.linalg.eigh((m + m.T) / 2)
        return (v * np.sqrt(np.clip(w, 0, None))) @ v.T

    mu_a, mu_b = fa.mean(0), fb.mean(0)
    sa, sb = np.cov(fa, rowvar=False), np.cov(fb, rowvar=False)
    ra = psd_sqrt(sa)
    cross = np.trace(psd_sqrt(ra @ sb @ ra))
    return float(max(((mu_a - mu_b) ** 2).sum() + np.trace(sa) + np.trace(sb) - 2.0 * cross, 0.0))


def render_fid(images_a, images_b, judge: JudgeNet | None = None) -> float:
    """Render-FID analogue: Fréchet distance of judge features of two image sets (each (N, 3, H, W), N >= 2).

    Lower is closer. Small sets give a biased (too high) value, as FID does: compare numbers computed
    with the same set sizes. With N << D = 128 the covariances are rank N - 1, so the value is dominated
    by the mean term and by *which shapes* are in a set: use >= 8 images from >= 2 shapes per set (4 views
    of one shape measure that shape more than its style; tests/test_judge.py compares 8 vs 8).
    """
    return frechet_distance(judge_features(images_a, judge).numpy(), judge_features(images_b, judge).numpy())
