"""artdeco-lite: a CPU-runnable, educational reference implementation of ART-DECO
(Chen et al., SIGGRAPH Asia 2025, "Arbitrary Text Guidance for 3D Detailizer Construction")."""
from . import voxels
from .voxels import structure_mask

__version__ = "0.1.0"
