"""Every blank of the solution notebooks catches the usual mistakes, and names them.

For each blank (a ``### BEGIN SOLUTION`` region, see ``scripts/make_student_notebooks.py``) this file runs the
blank's cell and its check cell, taken from the solution notebook, with the region replaced by a plausible wrong
fill, and asserts that the check cell fails with a hint that names the mistake; the notebook's own fill must pass.

The harness: the notebook's setup cells (``setup``, by cell id) run once per notebook into a namespace; each case
copies it (shallow), runs the ``reset`` cells (those whose objects a blank mutates, e.g. 06's model), then the blank
cell with the wrong fill substituted and the check cell. Every blank of every unit must have >= 2 cases here.
"""
from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NB = ROOT / "notebooks"
BEGIN, END = "### BEGIN SOLUTION", "### END SOLUTION"


@dataclass(frozen=True)
class Blank:
    notebook: str          # file name prefix, e.g. "03"
    cell: str              # id of the cell holding the blank
    check: str             # id of its check cell
    setup: tuple = ()      # ids of the cells that run once before (imports, data), or "code:..." stand-ins
    reset: tuple = ()      # ids of the cells re-run before every case (state that the blank mutates)
    region: int = 0        # which BEGIN/END region of the cell (0 = the first)


class Edit(tuple):
    """A wrong fill written as (old, new) replacements of the solution's own fill (each ``old`` occurs exactly once),
    so a case states only its mistake instead of repeating the whole blank."""

    def __new__(cls, *pairs):
        return super().__new__(cls, pairs)

    def apply(self, solution: str) -> str:
        for old, new in self:
            assert solution.count(old) == 1, f"{old!r} must occur once in the solution's fill"
            solution = solution.replace(old, new)
        return solution


def region_text(source: str, region: int) -> str:
    """The solution's fill of the ``region``-th marked block of ``source``, de-indented to the marker's."""
    out, n, inside, indent = [], -1, False, 0
    for line in source.splitlines():
        s = line.strip()
        if s.startswith(BEGIN):
            n, inside, indent = n + 1, True, len(line) - len(line.lstrip())
        elif s.startswith(END):
            inside = False
        elif inside and n == region:
            out.append(line[indent:] if s else "")
    return "\n".join(out)


def _notebook(prefix: str) -> dict:
    (path,) = NB.glob(f"{prefix}_*.ipynb")
    return json.loads(path.read_text())


def _cells(prefix: str) -> dict[str, str]:
    return {c["id"]: "".join(c["source"]) for c in _notebook(prefix)["cells"] if c["cell_type"] == "code"}


def substitute(source: str, region: int, fill: str | None) -> str:
    """``source`` with its ``region``-th marked block replaced by ``fill`` (re-indented to the marker's); None keeps
    the solution."""
    lines, out, n, inside = source.splitlines(keepends=True), [], -1, False
    for line in lines:
        s = line.strip()
        if s.startswith(BEGIN):
            n += 1
            inside = True
            indent = line[: len(line) - len(line.lstrip())]
            if n == region and fill is not None:
                out += [indent + f + "\n" if f.strip() else "\n" for f in fill.strip("\n").splitlines()]
            keep = n != region or fill is None
            continue
        if s.startswith(END):
            inside = False
            continue
        if not inside or keep:
            out.append(line)
    if n < region:
        raise ValueError(f"no region {region} in the cell")
    return "".join(out)


_SETUP: dict = {}


def run_case(blank: Blank, fill: str | Edit | None) -> str:
    """Run ``blank`` with ``fill`` and its check cell; returns what the check raised ("" when it passed)."""
    cells = _cells(blank.notebook)
    if isinstance(fill, Edit):
        fill = fill.apply(region_text(cells[blank.cell], blank.region))
    key = (blank.notebook, blank.setup)
    if key not in _SETUP:
        ns: dict = {"__name__": "__main__"}
        cwd = os.getcwd()
        os.chdir(NB)  # the notebooks run from notebooks/ (relative ../outputs paths)
        try:
            import matplotlib
            matplotlib.use("Agg")
            for cid in blank.setup:  # a cell id, or "code:" + a few lines standing in for a slow cell
                src = cid[5:] if cid.startswith("code:") else cells[cid]
                exec(compile(src, f"<{blank.notebook}:{cid[:20]}>", "exec"), ns)
        finally:
            os.chdir(cwd)
        _SETUP[key] = ns
    ns = dict(_SETUP[key])
    cwd = os.getcwd()
    os.chdir(NB)
    try:
        for cid in blank.reset:
            exec(compile(cells[cid], f"<{blank.notebook}:{cid}>", "exec"), ns)
        exec(compile(substitute(cells[blank.cell], blank.region, fill), f"<{blank.notebook}:{blank.cell}>", "exec"), ns)
        try:
            exec(compile(cells[blank.check], f"<{blank.notebook}:{blank.check}>", "exec"), ns)
        except AssertionError as e:
            return str(e)
    finally:
        os.chdir(cwd)
        import matplotlib.pyplot as plt
        plt.close("all")
    return ""


# ----------------------------------------------------------------------------------------------- the blanks
IMP07 = """code:import numpy as np
import torch
from artdeco_lite.metrics import strict_iou, loose_iou
from artdeco_lite.apps.claims import MIN_EFFECT, SPREAD, compare
from artdeco_lite.teaching import Checks, check"""
B = {
    "01 dilate": Blank("01", "a2422a77", "c01-check-dilate", setup=("3ec9100a",)),
    "01 upsample": Blank("01", "c01-mask", "c01-check-mask", setup=("3ec9100a", "a2422a77"), region=0),
    "01 mask": Blank("01", "c01-mask", "c01-check-mask", setup=("3ec9100a", "a2422a77"), region=1),
    "02 cnn": Blank("02", "c02-scratch", "c02-scratch-check", setup=("328d4e10",), region=0),
    "02 heads": Blank("02", "c02-scratch", "c02-scratch-check", setup=("328d4e10",), region=1),
    "02 receptive field": Blank("02", "3d4e4584", "c02-rf-check", setup=("328d4e10",)),
    "03 transmittance": Blank("03", "dd4831c9", "c03-check-composite", setup=("57c36dc8", "98044e5c", "7f2fdc64")),
    "03 colour": Blank("03", "c03-colour", "c03-check-colour",
                       setup=("57c36dc8", "98044e5c", "7f2fdc64", "dd4831c9", "c03-check-composite")),
    **{f"04 {n}": Blank("04", "c04-yourturn", "c04-yourturn-check", region=r,
                        setup=("b7bc55a0", "406d9fdb", "e2127183", "ea459e65"))
       for r, n in enumerate(("forward", "x0", "cfg"))},
    "05 sds": Blank("05", "67bbf6cd", "c05-check-sds", setup=("ce6ed6e6",)),
    "05 ism": Blank("05", "ism-writeout", "ism-check", setup=("ce6ed6e6", "f1d030fb")),
    "06 step": Blank("06", "c06-step", "c06-step-check", setup=("0f39c9a8", "1ff5b07e"), reset=("c06-step-setup",)),
    # 07's first cell reads the stored reproduce run (or makes a live one): the blanks need only its imports
    "07 iou": Blank("07", "c07-iou", "c07-iou-check", setup=(IMP07, "88343d6a")),
    "07 compare": Blank("07", "c07-compare", "c07-compare-check", setup=(IMP07,)),
    "08 box": Blank("08", "c08-edit", "c08-edit-check", setup=("482f02f5", "a6e346d0", "3ff62654")),
}

# (blank, label, wrong fill (the region's code, or an Edit of the solution's), regex the failure must match)
CASES = [
    ("01 dilate", "6-neighbourhood", """
k = v.shape[0]
pad = np.pad(v, 1)
out = v.copy()
for a, b, c in ((0, 1, 1), (2, 1, 1), (1, 0, 1), (1, 2, 1), (1, 1, 0), (1, 1, 2)):
    out |= pad[a:a + k, b:b + k, c:c + k]
return out""", r"6-neighbour"),
    ("01 dilate", "np.roll wraps around", """
out = v.copy()
for a in (-1, 0, 1):
    for b in (-1, 0, 1):
        for c in (-1, 0, 1):
            out |= np.roll(v, (a, b, c), axis=(0, 1, 2))
return out""", r"np\.roll wraps"),
    ("01 dilate", "two voxels", """
k = v.shape[0]
pad = np.pad(v, 2)
out = np.zeros_like(v)
for a in range(5):
    for b in range(5):
        for c in range(5):
            out |= pad[a:a + k, b:b + k, c:c + k]
return out""", r"grown by 2"),
    ("01 upsample", "np.tile", "return np.tile(v, (factor, factor, factor))", r"np\.tile"),
    ("01 upsample", "one axis only", "return v.repeat(factor, axis=0)", r"wrong shape"),
    ("01 mask", "no dilation", "return my_upsample_nearest(v, factor)", r"dilation is missing"),
    ("01 mask", "dilate after upsampling", "return my_dilate(my_upsample_nearest(v, factor))", r"dilated after upsampling"),
    ("02 cnn", "activation after the last conv", """
for conv, d in zip(L[:5], (1, 2, 2, 1, 1)):
    x = F.leaky_relu(F.conv3d(x, conv.weight, conv.bias, padding=d, dilation=d), slope)
for j in (5, 7):
    x = F.leaky_relu(F.conv_transpose3d(x, L[j].weight, L[j].bias, stride=2, padding=1), slope)
    x = F.leaky_relu(F.conv3d(x, L[j + 1].weight, L[j + 1].bias, padding=1), slope)
return x""", r"LeakyReLU after the last conv"),
    ("02 cnn", "no dilation", """
for conv in L[:5]:
    x = F.leaky_relu(F.conv3d(x, conv.weight, conv.bias, padding=1), slope)
for j in (5, 7):
    x = F.leaky_relu(F.conv_transpose3d(x, L[j].weight, L[j].bias, stride=2, padding=1), slope)
    x = F.conv3d(x, L[j + 1].weight, L[j + 1].bias, padding=1)
    if j == 5:
        x = F.leaky_relu(x, slope)
return x""", r"dilation 1 in every coarse conv"),
    ("02 heads", "sigmoid density", """
density = torch.sigmoid(my_upsample_cnn(det.G_d, v)) * mask
albedo = torch.sigmoid(my_upsample_cnn(det.G_a, v))
return density, albedo""", r"sigmoid instead of softplus"),
    ("02 heads", "no mask", """
density = F.softplus(my_upsample_cnn(det.G_d, v))
albedo = torch.sigmoid(my_upsample_cnn(det.G_a, v))
return density, albedo""", r"mask is missing"),
    ("02 heads", "softplus albedo", """
density = F.softplus(my_upsample_cnn(det.G_d, v)) * mask
albedo = F.softplus(my_upsample_cnn(det.G_a, v))
return density, albedo""", r"softplus instead of sigmoid for the albedo"),
    ("02 receptive field", "coarse convs only", "return sum(m.dilation[0] for m in list(layers)[:len(layers) - 4])",
     r"only the coarse convs"),
    ("02 receptive field", "transposed conv as a conv", """
lo, hi = 0, factor - 1
for m in reversed(list(layers)):
    k, p, d = m.kernel_size[0], m.padding[0], m.dilation[0]
    lo, hi = lo - p, hi - p + d * (k - 1)
return max(-lo, hi)""", r"too far"),
    ("02 receptive field", "one fine voxel, rounding inwards", """
lo, hi = 0, 0
for m in reversed(list(layers)):
    k, s, p, d = m.kernel_size[0], m.stride[0], m.padding[0], m.dilation[0]
    if isinstance(m, torch.nn.ConvTranspose3d):
        lo, hi = (lo + p - d * (k - 1)) // s, (hi + p) // s
    else:
        lo, hi = lo - p, hi - p + d * (k - 1)
return max(-lo, hi)""", r"too short|too far"),
    ("03 transmittance", "T includes sample i", """
alpha = 1.0 - torch.exp(-sigma * dl)
T = torch.cumprod(1.0 - alpha, 0)
return T, T * alpha""", r"off by one sample"),
    ("03 transmittance", "no delta", """
alpha = 1.0 - torch.exp(-sigma)
T = torch.cumprod(torch.cat([torch.ones(1), 1.0 - alpha[:-1]]), 0)
return T, T * alpha""", r"delta missing"),
    ("03 transmittance", "w = alpha", """
alpha = 1.0 - torch.exp(-sigma * dl)
T = torch.cumprod(torch.cat([torch.ones(1), 1.0 - alpha[:-1]]), 0)
return T, alpha""", r"transmittance factor T_i is missing"),
    ("03 colour", "no background", "return (ws[:, None] * colour).sum(0)", r"background term missing"),
    ("03 colour", "background x opacity", "return (ws[:, None] * colour).sum(0) + ws.sum() * background",
     r"weighted by the opacity"),
    ("03 colour", "background at full weight", "return (ws[:, None] * colour).sum(0) + background", r"full weight"),
    ("04 forward", "abar instead of its root", """
ab = abar[t].float().view(-1, 1, 1, 1)
return ab * x0 + (1 - ab) * eps""", r"sqrt\(abar_t\)"),
    ("04 forward", "alpha and sigma swapped", """
ab = abar[t].float().view(-1, 1, 1, 1)
return (1 - ab).sqrt() * x0 + ab.sqrt() * eps""", r"swapped"),
    ("04 x0", "no division by alpha", """
ab = abar[t].float().view(-1, 1, 1, 1)
return x_t - (1 - ab).sqrt() * eps_hat""", r"division by alpha_t is missing"),
    ("04 x0", "plus sigma eps", """
ab = abar[t].float().view(-1, 1, 1, 1)
return (x_t + (1 - ab).sqrt() * eps_hat) / ab.sqrt()""", r"sign of sigma_t eps_hat"),
    ("04 cfg", "threestudio convention", "return eps_cond + scale * (eps_cond - eps_uncond)", r"threestudio"),
    ("04 cfg", "reversed direction", "return eps_cond + scale * (eps_uncond - eps_cond)", r"guidance direction"),
    ('05 sds', 'Eq. (1) as printed, no 1/2', Edit(('loss_eps = 0.5 * ', 'loss_eps = '), ('loss_x0 = 0.5 * ((x - x0_hat.detach()) ** 2).sum() / x.shape[0]          # Eq. (1)', 'loss_x0 = ((x - x0_hat.detach()) ** 2).sum() / x.shape[0]')), '1/2 of Eq. \\(1\\)'),
    ('05 sds', 'mean instead of sum', Edit(('- target) ** 2).sum', '- target) ** 2).mean'), ('detach()) ** 2).sum() / x.shape[0]          # Eq. (1)', 'detach()) ** 2).mean() / x.shape[0]')), 'mean instead of sum'),
    ('05 sds', 'threestudio CFG', Edit(('  eps_hat = eps_u + s_cfg * (eps_c - eps_u)                  # CFG', '  eps_hat = eps_c + s_cfg * (eps_c - eps_u)')), 'threestudio'),
    ('05 sds', 'w = sigma', Edit(('grad = sigma**2 * (eps_hat - eps)                              # w(t) = sigma_t^2', 'grad = sigma * (eps_hat - eps)')), 'not sigma_t'),
    ('05 sds', 'sign of grad flipped', Edit((' sigma**2 * (eps_hat - eps)                              # w(t) = sigma_t^2', ' sigma**2 * (eps - eps_hat)')), 'sign is flipped'),
    ('05 ism', 'per-view std rescale', Edit(('target_text.std() / target.std(', 'target_text.std(dim=(1, 2, 3), keepdim=True) / target.std(dim=(1, 2, 3), keepdim=True')), 'per group'),
    ('05 ism', 'no std rescale', Edit(('target = target * (target_text.std() / target.std())', '')), 'rescale .* is missing'),
    ('05 ism', 'one inversion step', Edit(('for i in range(2', 'for i in range(1'), ('a, b = s_img * i // 2, s_img * (i + 1) // 2', 'a, b = s_img * i, s_img * (i + 1)')), 'one DDIM inversion step'),
    ('06 step', 'RNG order: background coin before the cameras', Edit(('cams = sample_camera_groups(gen, tiny.n_groups, n_views=prior.num_views)   # one MVDream group of 4 views\n', ''), ('random_bg = float(torch.rand((), generator=gen)) < tiny.random_background_p', 'random_bg = float(torch.rand((), generator=gen)) < tiny.random_background_p\ncams = sample_camera_groups(gen, tiny.n_groups, n_views=prior.num_views)')), 'RNG order'),
    ('06 step', 'symmetric mask loss', Edit(('l_reg = (torch.where(err > 0, tiny.mask_loss.outside_weight, 1.0) * ', 'l_reg = (')), 'growth weight is missing'),
    ('06 step', 'growth weight on the wrong side', Edit(('torch.where(err >', 'torch.where(err <')), 'wrong side'),
    ('06 step', 'no lambda_reg', Edit(('s = sds.loss + lam * l', 's = sds.loss + l')), 'lambda_reg is missing'),
    ('06 step', 'official lambda without the x30', Edit(('ss = sds.loss + lam', 'ss = sds.loss + sched_t.lambda_reg(step)')), 'lambda_reg_scale'),
    ("07 iou", "Strict and Loose swapped", """
k = v.shape[0]
f = density.shape[0] // k
v_prime = (density > threshold).reshape(k, f, k, f, k, f).any(axis=(1, 3, 5))
inter = (v & v_prime).sum()
return float(inter / v.sum()), float(inter / (v | v_prime).sum())""", r"this is Loose-IoU"),
    ("07 iou", "Loose over |v'|", """
k = v.shape[0]
f = density.shape[0] // k
v_prime = (density > threshold).reshape(k, f, k, f, k, f).any(axis=(1, 3, 5))
inter = (v & v_prime).sum()
return float(inter / (v | v_prime).sum()), float(inter / v_prime.sum())""", r"divided by \|v'\|"),
    ("07 iou", "pool with all", """
k = v.shape[0]
f = density.shape[0] // k
v_prime = (density > threshold).reshape(k, f, k, f, k, f).all(axis=(1, 3, 5))
inter = (v & v_prime).sum()
return float(inter / (v | v_prime).sum()), float(inter / v.sum())""", r"max-pool is `any`"),
    ("07 compare", "population std", """
diff = (np.mean(xa) - np.mean(xb)) * (1 if better == "higher" else -1)
thr = max(SPREAD * np.sqrt((np.std(xa) ** 2 + np.std(xb) ** 2) / 2), MIN_EFFECT.get(key, 0.0))
return diff, thr, "a better" if diff > thr else "b better" if -diff > thr else "within noise"
""", r"sample stds"),
    ("07 compare", "no floor", """
diff = (np.mean(xa) - np.mean(xb)) * (1 if better == "higher" else -1)
thr = SPREAD * np.sqrt((np.std(xa, ddof=1) ** 2 + np.std(xb, ddof=1) ** 2) / 2)
return diff, thr, "a better" if diff > thr else "b better" if -diff > thr else "within noise"
""", r"floor is missing"),
    ("07 compare", "lower-is-better ignored", """
diff = np.mean(xa) - np.mean(xb)
thr = max(SPREAD * np.sqrt((np.std(xa, ddof=1) ** 2 + np.std(xb, ddof=1) ** 2) / 2), MIN_EFFECT.get(key, 0.0))
return diff, thr, "a better" if diff > thr else "b better" if -diff > thr else "within noise"
""", r"lower-is-better"),
    ("08 box", "exclusive slider ends", """
out = v.copy()
(x0, x1), (y0, y1), (z0, z1) = x_range, y_range, z_range
out[x0:x1, y0:y1, z0:z1] = add
return out""", r"inclusive"),
    ("08 box", "edits its input in place", """
(x0, x1), (y0, y1), (z0, z1) = x_range, y_range, z_range
v[x0:x1 + 1, y0:y1 + 1, z0:z1 + 1] = add
return v""", r"in place"),
    ("08 box", "axes reversed", """
out = v.copy()
(x0, x1), (y0, y1), (z0, z1) = x_range, y_range, z_range
out[z0:z1 + 1, y0:y1 + 1, x0:x1 + 1] = add
return out""", r"axes reversed"),
]


def test_every_blank_has_two_wrong_fills():
    """Every marked region of every unit 01-08 is listed in B and has >= 2 wrong fills in CASES."""
    regions = set()
    for path in sorted(NB.glob("0[1-8]_*.ipynb")):
        for c in json.loads(path.read_text())["cells"]:
            n = "".join(c["source"]).count(BEGIN) if c["cell_type"] == "code" else 0
            regions |= {(path.name[:2], c["id"], r) for r in range(n)}
    listed = {(b.notebook, b.cell, b.region) for b in B.values()}
    assert regions == listed, f"blanks not listed here: {sorted(regions - listed)}; listed, not in a notebook: {sorted(listed - regions)}"
    for name in B:
        assert sum(c[0] == name for c in CASES) >= 2, f"{name}: fewer than 2 wrong fills"
    assert {u for u, _, _ in regions} >= {f"{i:02d}" for i in range(1, 9)}


@pytest.mark.parametrize("name", list(B))
def test_right_fill_passes(name):
    t0 = time.perf_counter()
    assert run_case(B[name], None) == ""
    assert time.perf_counter() - t0 < 60


@pytest.mark.parametrize("name,label,fill,pattern", CASES, ids=[f"{c[0]}: {c[1]}" for c in CASES])
def test_wrong_fill_fails_with_its_hint(name, label, fill, pattern):
    t0 = time.perf_counter()
    failure = run_case(B[name], fill)
    assert failure, f"{name}: the wrong fill '{label}' passes its check cell"
    assert "hint:" in failure and re.search(pattern, failure), f"{name}, '{label}': no hint /{pattern}/ in:\n{failure}"
    assert time.perf_counter() - t0 < 20
