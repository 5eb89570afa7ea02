"""artdeco-lite: a CPU-runnable, educational reference implementation of ART-DECO
(Chen et al., SIGGRAPH Asia 2025, "Arbitrary Text Guidance for 3D Detailizer Construction").

The tiny public API (everything else lives in the submodules the notebooks import)::

    import artdeco_lite as ad
    det = ad.load_detailizer(ad.list_detailizers()[0])       # a shipped, trained detailizer
    density, albedo = det.detailize(voxels)                  # bool (k,k,k) -> (4k,)^3, (4k,)^3 x 3
    ad.export_mesh(density, albedo, "chair.glb")             # marching cubes at density 30
    ad.strict_iou(density, voxels), ad.loose_iou(density, voxels)

    prior = ad.load_toy_prior()                              # the shipped toy multi-view prior (a Guidance)
    result = ad.train_detailizer(ad.TrainConfig.preset("toy", prompt="a brick chair"), prior)  # the toy recipe

Visualisation (``artdeco_lite.ui.viz``, ``fieldviz``, ``widgets``) imports pyvista / ipywidgets and is not imported
here, so ``import artdeco_lite`` stays light.
"""
from . import voxels
from .api import detailizer_info, list_detailizers, load_detailizer
from .cameras import canonical_views, sample_camera_group
from .toy.datasets import load_coarse_dataset
from .export import export_mesh
from .guidance import GaussianGuidance, Guidance
from .losses import mask_loss, sds_loss
from .metrics import loose_iou, strict_iou
from .networks import Detailizer
from .render import render
from .toy.shapes import make_shape
from .toy.toy_prior import ToyMVDiffusion, load_toy_prior
from .toy.training import train_detailizer
from .train import TrainConfig
from .voxels import structure_mask

__version__ = "0.1.0"  # the one version source: pyproject.toml reads it (dynamic = ["version"])

__all__ = [
    "Detailizer", "load_detailizer", "list_detailizers", "detailizer_info", "export_mesh",
    "strict_iou", "loose_iou", "structure_mask", "make_shape", "load_coarse_dataset",
    "Guidance", "GaussianGuidance", "ToyMVDiffusion", "load_toy_prior",
    "render", "sample_camera_group", "canonical_views", "sds_loss", "mask_loss",
    "TrainConfig", "train_detailizer", "voxels", "__version__",
]
