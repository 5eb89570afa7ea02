"""Mesh export: marching cubes at the documented iso-level, world coordinates, colours, file formats, atomicity."""
import os

import numpy as np
import pytest
import trimesh

from artdeco_lite.export import EXPORT_THRESHOLD, density_to_mesh, export_mesh


def _cube(K=16, lo=4, hi=12, value=100.0):
    d = np.zeros((K, K, K), np.float32)
    d[lo:hi, lo:hi, lo:hi] = value
    return d


def test_solid_cube_bounds_follow_voxel_centres_and_interpolation():
    # Voxels 4..11 of 16 span [-0.5, 0.5]. The last occupied centre is -1 + 11.5 * 2/16 = 0.4375; marching cubes
    # puts the surface where the density crosses 30 between 100 (that centre) and 0 (the next, 0.125 further):
    # 0.4375 + 0.125 * (100 - 30) / 100 = 0.525.
    mesh = density_to_mesh(_cube(), None)
    np.testing.assert_allclose(mesh.bounds, [[-0.525] * 3, [0.525] * 3], atol=1e-6)
    assert mesh.is_watertight and mesh.volume > 0  # closed, normals point outward
    # At density = 2 x threshold the surface sits exactly on the voxel faces.
    np.testing.assert_allclose(density_to_mesh(_cube(value=60.0), None, threshold=30).bounds,
                               [[-0.5] * 3, [0.5] * 3], atol=1e-6)


def test_grid_filling_cube_closes_at_the_border_inside_unit_cube():
    mesh = density_to_mesh(np.full((8, 8, 8), 100.0, np.float32), None)
    np.testing.assert_allclose(mesh.bounds, [[-1.0] * 3, [1.0] * 3])
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(8.0, rel=0.05)  # ~ the whole [-1, 1]^3 (corners are chamfered)


def test_axes_are_x_y_z():
    d = np.zeros((16, 16, 16), np.float32)
    d[12:16, 0:4, 0:16] = 100.0  # +x, -y, full height
    lo, hi = density_to_mesh(d, None).bounds
    assert lo[0] > 0.4 and hi[1] < -0.4 and lo[2] == -1.0 and hi[2] == 1.0


def test_vertex_colours_come_from_albedo_weighted_by_density():
    d = _cube()
    albedo = np.zeros(d.shape + (3,), np.float32)
    albedo[..., 2] = 1.0  # blue everywhere ...
    albedo[4:12, 4:12, 4:12] = (1.0, 0.0, 0.0)  # ... red where there is density
    colors = density_to_mesh(d, albedo).visual.vertex_colors
    assert colors.shape[1] == 4
    np.testing.assert_array_equal(np.unique(colors, axis=0), [[255, 0, 0, 255]])  # empty voxels do not bleed


@pytest.mark.parametrize("suffix", [".glb", ".ply", ".obj"])
def test_export_formats_reload_with_colours(tmp_path, suffix):
    rng = np.random.default_rng(0)
    d = _cube(K=16, lo=2, hi=16)  # touches the +x/+y/+z border
    albedo = rng.random(d.shape + (3,)).astype(np.float32)
    path = tmp_path / f"shape{suffix}"
    written = export_mesh(d, albedo, path)
    back = trimesh.load(path, force="mesh", process=False)
    assert len(back.faces) == len(written.faces) > 0
    assert np.abs(back.vertices).max() <= 1.0 + 1e-6
    assert back.visual.kind == "vertex"
    c = np.asarray(back.visual.vertex_colors)
    assert c.shape == (len(back.vertices), 4) and c[:, :3].std() > 0  # real, varying colours
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary file left
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # normal permissions, not mkstemp's 0600


def test_bad_suffix_and_empty_density_write_nothing(tmp_path):
    with pytest.raises(ValueError, match="unknown mesh format"):
        export_mesh(_cube(), None, tmp_path / "shape.stl")
    with pytest.raises(ValueError, match="nothing to export.*max density 29"):
        export_mesh(np.full((8, 8, 8), 29.0, np.float32), None, tmp_path / "empty.glb")
    assert list(tmp_path.iterdir()) == []
    # A failed export leaves an existing file untouched.
    keep = tmp_path / "keep.ply"
    keep.write_bytes(b"old")
    with pytest.raises(ValueError):
        export_mesh(np.zeros((8, 8, 8), np.float32), None, keep)
    assert keep.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["keep.ply"]


def test_bad_albedo_and_density_shapes():
    with pytest.raises(ValueError, match="albedo must have shape"):
        density_to_mesh(_cube(), np.zeros((16, 16, 16), np.float32))
    with pytest.raises(ValueError, match="NaN"):
        density_to_mesh(np.full((4, 4, 4), np.nan), None)


def test_smoothing_keeps_the_shape_inside_the_cube():
    raw = density_to_mesh(_cube(K=16, lo=0, hi=16), None)
    smooth = density_to_mesh(_cube(K=16, lo=0, hi=16), None, smooth=True)
    assert np.abs(smooth.vertices).max() <= 1.0
    assert smooth.volume == pytest.approx(raw.volume, rel=0.1)
    assert EXPORT_THRESHOLD == 30.0
