"""Public detailizer API: list / load / info on checkpoints saved to a temporary folder."""
from pathlib import Path

import pytest
import torch

from artdeco_lite import api
from artdeco_lite.networks import Detailizer


@pytest.fixture()
def ckpt_dir(tmp_path):
    torch.manual_seed(0)
    for name, prompt in [("zebra_chair", "a striped chair"), ("a_wooden_chair", "a wooden chair")]:
        Detailizer(width=2).save(tmp_path / f"{name}.pt", prompt=prompt, category="chair", steps=7, seed=3)
    (tmp_path / "notes.txt").write_text("not a checkpoint")
    (tmp_path / ".tmp_partial.pt").write_bytes(b"")  # an interrupted save: never listed
    return tmp_path


def test_data_dir_is_the_repository_data_folder():
    repo = Path(api.__file__).resolve().parent.parent
    assert api.DATA_DIR == repo / "data" and api.CHECKPOINT_DIR == repo / "data" / "checkpoints"


def test_list_is_sorted_stems_of_pt_files(ckpt_dir, tmp_path):
    assert api.list_detailizers(ckpt_dir) == ["a_wooden_chair", "zebra_chair"]
    assert api.list_detailizers(tmp_path / "missing", missing_ok=True) == []
    with pytest.raises(FileNotFoundError, match="ARTDECO_DATA_DIR"):  # missing data is said, not hidden as []
        api.list_detailizers(tmp_path / "missing")


def test_load_by_name_and_by_path_give_the_same_weights(ckpt_dir):
    a = api.load_detailizer("zebra_chair", ckpt_dir)
    b = api.load_detailizer(str(ckpt_dir / "zebra_chair.pt"))
    assert isinstance(a, Detailizer) and not a.training
    assert a.config.width == 2
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)
    assert a.metadata["prompt"] == "a striped chair"


def test_info_returns_metadata(ckpt_dir):
    info = api.detailizer_info("a_wooden_chair", ckpt_dir)
    assert (info["prompt"], info["category"], info["steps"], info["seed"]) == ("a wooden chair", "chair", 7, 3)
    assert info["path"].endswith("a_wooden_chair.pt") and info["num_parameters"] > 0


def test_unknown_name_lists_available(ckpt_dir):
    with pytest.raises(ValueError, match=r"unknown detailizer 'nope'; available: a_wooden_chair, zebra_chair"):
        api.load_detailizer("nope", ckpt_dir)
    with pytest.raises(ValueError, match="none shipped"):
        api.load_detailizer("nope", ckpt_dir / "empty")


def test_missing_and_corrupt_files_raise_value_error(ckpt_dir):
    with pytest.raises(ValueError, match="not found"):
        api.load_detailizer(str(ckpt_dir / "missing.pt"))
    bad = ckpt_dir / "broken.pt"
    bad.write_bytes(b"this is not a torch file")
    with pytest.raises(ValueError, match="not a readable Detailizer checkpoint"):
        api.load_detailizer("broken", ckpt_dir)
