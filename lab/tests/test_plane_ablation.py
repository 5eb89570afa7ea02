"""lab/scripts/plane_ablation.py (issue 11): flattening one position plane keeps its mean and the rest of the detailizer."""
import importlib.util
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "scripts"))  # the script imports train_detailizers from its folder
_spec = importlib.util.spec_from_file_location("plane_ablation", REPO / "lab" / "scripts" / "plane_ablation.py")
pa = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pa)


def test_flattened_plane_is_its_mean_and_nothing_else_moves(tmp_path):
    from artdeco_lite.api import load_detailizer

    before = load_detailizer("chair_wooden")
    after = load_detailizer(pa.flattened("chair_wooden", [0], tmp_path))
    p0, q0 = before.pos_albedo[0, :, 0], after.pos_albedo[0, :, 0]
    assert p0.std() > 0.1 and q0.std(dim=(-1, -2)).max() == 0  # the pattern is gone ...
    torch.testing.assert_close(q0.mean(dim=(-1, -2)), p0.mean(dim=(-1, -2)))  # ... its colour offset kept
    a, b = before.state_dict(), after.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a if k != "pos_albedo")
    assert torch.equal(a["pos_albedo"][:, :, 1:], b["pos_albedo"][:, :, 1:])
    assert after.metadata["prompt"] == before.metadata["prompt"]
    assert "eval" not in after.metadata and after.metadata["flattened_albedo_planes"] == [0]  # not the original's
    both = load_detailizer(pa.flattened("chair_wooden", [1, 2], tmp_path))
    assert torch.equal(both.pos_albedo[:, :, 0], before.pos_albedo[:, :, 0])
    assert both.pos_albedo[0, :, 1:].std(dim=(-1, -2)).max() == 0
