"""Tests of the mesh voxelizer (artdeco_lite/voxelize.py), on meshes built with trimesh.creation."""
import numpy as np
import pytest
import trimesh

from artdeco_lite.voxelize import normalize_vertices, voxelize_mesh


def _box(half, centre=(0.0, 0.0, 0.0)):
    return trimesh.creation.box(extents=(2 * half,) * 3,
                                transform=trimesh.transformations.translation_matrix(centre))


@pytest.mark.parametrize("half, per_axis", [(0.45, 8), (0.5, 8), (0.55, 10), (0.3, 6)])
def test_cube_gives_the_voxels_it_overlaps(half, per_axis):
    """An axis-aligned cube [-h, h]^3 at k = 16 occupies exactly the voxels whose open interior it
    overlaps: h = 0.45 -> indices 4..11 (8 per axis); h = 0.5 lies on voxel faces -> still 8."""
    v = voxelize_mesh(_box(half), 16, normalize=False)
    assert v.sum() == per_axis ** 3
    lo = (16 - per_axis) // 2
    assert v[lo:lo + per_axis, lo:lo + per_axis, lo:lo + per_axis].all()


def test_normalized_cube_fills_the_grid_and_surface_only_is_hollow():
    assert voxelize_mesh(_box(0.2, (5.0, -3.0, 1.0)), 8).sum() == 8 ** 3
    shell = voxelize_mesh(_box(0.45), 16, fill=False, normalize=False)
    assert shell.sum() == 8 ** 3 - 6 ** 3


def test_overlapping_union_without_boolean_op():
    a, b = _box(0.5), _box(0.5, (0.5, 0.0, 0.0))
    v = voxelize_mesh(trimesh.util.concatenate([a, b]), 16, normalize=False)
    assert v.sum() == 12 * 8 * 8                  # x in [-0.5, 1.0] -> 12 voxels, not the XOR


def test_flipped_normals_still_fill():
    m = _box(0.45)
    m.invert()
    assert voxelize_mesh(m, 16, normalize=False).sum() == 512


def test_sphere_volume_close_to_analytic():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    inside = voxelize_mesh(s, 32, normalize=False)
    expected = 4 / 3 * np.pi * 0.8 ** 3 / (2 / 32) ** 3
    assert 0.95 * expected < inside.sum() < 1.25 * expected    # surface voxels add a thin shell


def test_thin_plate_is_kept():
    plate = trimesh.creation.box(extents=(1.0, 1.0, 0.02),      # much thinner than a voxel,
                                 transform=trimesh.transformations.translation_matrix((0, 0, 0.06)))
    v = voxelize_mesh(plate, 16, normalize=False)                 # inside layer z in [0, 0.125]
    assert np.flatnonzero(v.any(axis=(0, 1))).tolist() == [8] and v.sum() == 8 * 8


def test_up_axis_and_ground():
    tall_y = trimesh.creation.box(extents=(0.2, 1.0, 0.2))      # tall along y
    vz = voxelize_mesh(tall_y, 16, up="y")
    lo = np.argwhere(vz).min(0); hi = np.argwhere(vz).max(0)
    assert hi[2] - lo[2] + 1 == 16 and (hi[:2] - lo[:2] + 1 == 4).all()    # now tall along z
    flat = voxelize_mesh(trimesh.creation.box(extents=(1.0, 1.0, 0.25)), 16)
    assert flat[:, :, 0].all() and not flat[:, :, 4:].any()                  # on the ground
    np.testing.assert_allclose(normalize_vertices([[0, 0, 0], [2, 1, 1]]).max(0), [1, 0.5, -0.0], atol=1e-12)


def test_cylinder_is_round():
    cyl = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=48)
    v = voxelize_mesh(cyl, 16, normalize=False)
    col = v[:, :, 8]
    assert col[8, 8] and col[4, 8] and not col[0, 0] and not col[3, 3]
    assert np.array_equal(col, col.T)                             # symmetric in x and y


def test_bad_input():
    with pytest.raises(ValueError, match="faces"):
        voxelize_mesh(trimesh.Trimesh(), 16)
    with pytest.raises(ValueError, match="up must be"):
        voxelize_mesh(_box(0.5), 16, up="x")
    with pytest.raises(ValueError, match="k must be"):
        voxelize_mesh(_box(0.5), 0)
