"""lab/scripts/albedo_saturation.py: one row of the saturated-albedo table (moved from tests/test_metrics.py)."""
import importlib.util
from pathlib import Path

import torch

SCRIPT = Path(__file__).resolve().parents[2] / "lab" / "scripts" / "albedo_saturation.py"


def test_albedo_saturation_script_rows(capsys):
    spec = importlib.util.spec_from_file_location("albedo_saturation", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    from artdeco_lite.networks import Detailizer

    torch.manual_seed(0)
    det = Detailizer(width=2, density_bias=40.0).eval()  # untrained: albedo near 0.5, nothing saturated
    det.metadata.update(prompt="a brick building", category="building")
    ours, truth = mod.saturation_row(det, shapes_per_category=1)
    assert ours == 0.0 and truth == 0.0
