"""lab/scripts/shell_growth.py (issue 11, Strict-IoU): Eq. (2) sees a filled one-voxel shell, and the shipped striped
detailizers, trained with ``mask_outside_weight``, grow (almost) nothing into it."""
import importlib.util
import re
from pathlib import Path

import pytest

from artdeco_lite.paths import data_path

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("shell_growth", REPO / "lab" / "scripts" / "shell_growth.py")
sg = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sg)


def _numbers(row: str) -> list[float]:
    return [float(x) for x in re.findall(r"\d+\.\d+(?:e[+-]\d+)?", row)]


def test_a_filled_shell_costs_far_more_mask_loss_than_the_coarse_shape():
    """So growth that survives training is not invisible to the mask loss: it is what SDS asks for."""
    (row,) = sg.mask_loss_rows(["chair"], "striped", n=1, groups=1)
    up, shell, truth = _numbers(row)
    assert shell > 10 * up  # a one-fine-voxel shell is about one pixel wide at 64 px
    assert truth > 10 * up  # the truth's own carving costs the same order (a larger lambda_reg stops it too)


def test_shipped_striped_detailizer_keeps_out_of_the_shell():
    path = data_path("checkpoints") / "furniture_striped.pt"
    if not path.is_file():
        pytest.skip("no shipped furniture_striped.pt")
    rows = sg.growth_rows(str(path), ["chair"], n=1)
    shell, carved, strict = _numbers(rows[0])
    assert shell < 5.0 and strict > 0.65  # the symmetric Eq. (2) gave 38-44 % and 0.29-0.32 on test chairs
