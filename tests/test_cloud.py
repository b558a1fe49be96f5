"""Point cloud steps against answers known from geometry."""

import cv2
import numpy as np
import pytest

from analysis.cloud import (
    depth_range_filter,
    euclidean_clusters,
    fit_plane_ransac,
    reproject,
    reproject_map,
    statistical_outlier_mask,
    transform,
    voxel_downsample,
    write_ply,
)

W, H, F, CX, CY, BASELINE = 640, 480, 800.0, 320.0, 240.0, 0.06


@pytest.fixture(scope="module")
def Q():
    K = np.array([[F, 0, CX], [0, F, CY], [0, 0, 1]])
    T = np.array([[-BASELINE], [0.0], [0.0]])  # right camera BASELINE to the right
    *_, Q, _, _ = cv2.stereoRectify(K, np.zeros(5), K, np.zeros(5), (W, H), np.eye(3), T, flags=cv2.CALIB_ZERO_DISPARITY)
    expected = [[1, 0, 0, -CX], [0, 1, 0, -CY], [0, 0, 0, F], [0, 0, 1 / BASELINE, 0]]
    np.testing.assert_allclose(Q, expected, atol=1e-9)
    return Q


def rot(axis, deg):
    rvec = np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis)
    return cv2.Rodrigues(rvec)[0]


def test_reproject_constant_disparity_is_a_fronto_parallel_plane(Q):
    disparity = np.full((H, W), 24.0, np.float32)
    points, (rows, cols) = reproject(disparity, Q)
    z = F * BASELINE / 24.0
    assert len(points) == H * W
    np.testing.assert_allclose(points[:, 2], z, rtol=1e-12)
    np.testing.assert_allclose(points[:, 0], (cols - CX) * z / F, atol=1e-12)
    np.testing.assert_allclose(points[:, 1], (rows - CY) * z / F, atol=1e-12)


PLANE = (0.2, -0.1, 1.0)


def planar_disparity():
    """The plane a X + b Y + c Z = 1 (PLANE) has disparity B (a (x - cx) + b (y - cy) + c f); a row without
    disparity, a few negative and zero ones."""
    a, b, c = PLANE
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    disparity = (BASELINE * (a * (x - CX) + b * (y - CY) + c * F)).astype(np.float32)
    disparity[10, :] = np.nan
    disparity[20, :5] = -1.0
    disparity[30, :7] = 0.0
    return disparity


def test_reproject_map_is_reproject_on_the_pixel_grid(Q):
    disparity = planar_disparity()
    points, (rows, cols) = reproject(disparity, Q)
    grid = reproject_map(disparity, Q)
    assert grid.shape == (H, W, 3)
    hit = np.zeros((H, W), bool)
    hit[rows, cols] = True
    assert (np.isfinite(grid).all(axis=-1) == hit).all()  # NaN exactly where reproject gives no point
    np.testing.assert_array_equal(grid[rows, cols], points)


def test_reproject_planar_disparity_gives_the_plane_and_skips_invalid_pixels(Q):
    disparity = planar_disparity()
    mask = np.ones((H, W), bool)
    mask[:, 600:] = False
    points, (rows, cols) = reproject(disparity, Q, mask)

    assert len(points) == 479 * 600 - 5 - 7
    assert not np.any(rows == 10) and not np.any(cols >= 600)
    np.testing.assert_allclose(points @ PLANE, 1.0, atol=1e-9)
    reference = cv2.reprojectImageTo3D(disparity, Q)[rows, cols]
    np.testing.assert_allclose(points, reference, rtol=1e-5, atol=1e-6)


def test_transform_rotates_translates_and_inverts():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(100, 3))
    T = np.eye(4)
    T[:3, :3] = rot([1, 2, 3], 40)
    T[:3, 3] = [0.1, -0.2, 0.3]
    moved = transform(points, T)
    np.testing.assert_allclose(moved, (T[:3, :3] @ points.T).T + T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(transform(moved, np.linalg.inv(T)), points, atol=1e-12)


def test_depth_range_filter_is_inclusive():
    points = np.array([[0, 0, 0.2], [0, 0, 0.3], [5, 5, 0.5], [0, 0, 0.8], [0, 0, 0.81]])
    assert depth_range_filter(points, 0.3, 0.8).tolist() == [False, True, True, True, False]


def test_voxel_downsample_gives_voxel_centroids_and_mean_colours():
    size = 0.01
    centres = (np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * size
    offsets = np.array(np.meshgrid(*[[-0.002, 0.002]] * 3, indexing="ij")).reshape(3, -1).T
    points = (centres[:, None, :] + offsets[None]).reshape(-1, 3)
    colors = np.tile(np.array([[0, 0, 0], [10, 20, 30]], np.uint8), (len(points) // 2, 1))
    extra = np.array([[0.051, 0.051, 0.051], [0.059, 0.053, 0.057]])  # two points in one more voxel
    down, down_colors = voxel_downsample(
        np.vstack([points, extra]), size, np.vstack([colors, [[100, 100, 100], [200, 0, 50]]]).astype(np.uint8)
    )

    assert len(down) == 28
    order = np.lexsort(down.T[::-1])
    expected = np.vstack([centres, extra.mean(axis=0)])
    np.testing.assert_allclose(down[order], expected[np.lexsort(expected.T[::-1])], atol=1e-15)
    assert np.all(down_colors[order][:-1] == [5, 10, 15])
    assert down_colors[order][-1].tolist() == [150, 50, 75]
    assert voxel_downsample(points, size)[1] is None


def test_statistical_outlier_mask_removes_far_points_and_keeps_the_surface():
    rng = np.random.default_rng(1)
    surface = np.column_stack([rng.uniform(0, 0.2, (5000, 2)), rng.normal(0, 0.0005, 5000)])
    outliers = np.column_stack([rng.uniform(0, 0.2, (20, 2)), rng.uniform(0.05, 0.1, 20)])
    keep = statistical_outlier_mask(np.vstack([surface, outliers]), k=50, std_ratio=1.0)
    assert not keep[5000:].any()
    assert keep[:5000].mean() > 0.9


def test_euclidean_clusters_separate_two_spheres_5cm_apart():
    rng = np.random.default_rng(2)

    def sphere(centre, n, radius=0.02):
        d = rng.normal(size=(n, 3))
        return centre + radius * d / np.linalg.norm(d, axis=1, keepdims=True)

    small = sphere([0.0, 0.0, 0.0], 1000)
    big = sphere([0.09, 0.0, 0.0], 2000)  # surfaces 5 cm apart
    strays = np.array([[0.3, 0.3, 0.3], [-0.3, 0.3, 0.0], [0.0, -0.3, 0.3]])
    labels = euclidean_clusters(np.vstack([small, big, strays]), tolerance=0.01, min_size=10)

    assert np.all(labels[1000:3000] == 0)  # largest first
    assert np.all(labels[:1000] == 1)
    assert np.all(labels[3000:] == -1)
    merged = euclidean_clusters(np.vstack([small, big]), tolerance=0.06)
    assert np.all(merged == 0)


def _plane_points(normal, offset, n, rng, extent=1.0, noise=0.002):
    """Points on normal . x = offset over a square of side extent, with noise along the normal."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(normal, [0, 1, 0] if abs(normal[1]) < 0.9 else [1, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    st = rng.uniform(-extent / 2, extent / 2, (n, 2))
    return offset * normal + st[:, :1] * e1 + st[:, 1:] * e2 + rng.normal(0, noise, (n, 1)) * normal


def test_ransac_finds_a_tilted_plane_among_30_percent_outliers():
    rng = np.random.default_rng(3)
    true_normal = np.array([np.sin(np.radians(25)), 0.0, np.cos(np.radians(25))])
    plane = _plane_points(true_normal, 0.5, 7000, rng)
    outliers = rng.uniform(-0.5, 1.0, (3000, 3))
    points = np.vstack([plane, outliers])
    normal, d, inliers = fit_plane_ransac(points, threshold=0.01, iterations=300, rng=0)

    assert np.degrees(np.arccos(min(1.0, normal @ true_normal))) < 0.3
    assert abs(d + 0.5) < 0.002  # normal . x + d = 0
    assert inliers[:7000].mean() > 0.99
    assert inliers[7000:].mean() < 0.05
    np.testing.assert_array_equal(inliers, np.abs(points @ normal + d) <= 0.01)


def test_ransac_max_tilt_prefers_the_ground_over_a_larger_wall():
    rng = np.random.default_rng(4)
    ground_normal = np.array([0.0, np.sin(np.radians(10)), np.cos(np.radians(10))])
    ground = _plane_points(ground_normal, -0.2, 3000, rng)
    wall = _plane_points([1.0, 0.0, 0.0], 0.3, 6000, rng)
    points = np.vstack([ground, wall, rng.uniform(-0.5, 0.5, (1000, 3))])

    normal, _, _ = fit_plane_ransac(points, 0.01, iterations=200, rng=1)
    assert abs(normal[2]) < 0.05  # unconstrained: the wall has more points
    normal, d, inliers = fit_plane_ransac(points, 0.01, iterations=200, max_tilt_deg=20, rng=1)
    assert np.degrees(np.arccos(min(1.0, normal @ ground_normal))) < 0.3
    assert abs(d - 0.2) < 0.002
    assert inliers[:3000].mean() > 0.99
    with pytest.raises(ValueError, match="no plane"):
        fit_plane_ransac(wall, 0.01, iterations=50, max_tilt_deg=20, rng=1)


@pytest.mark.parametrize("with_colors", [True, False])
def test_write_ply_binary_little_endian(tmp_path, with_colors):
    rng = np.random.default_rng(5)
    points = rng.normal(size=(50, 3))
    colors = rng.integers(0, 256, (50, 3), dtype=np.uint8) if with_colors else None
    path = tmp_path / "cloud.ply"
    write_ply(path, points, colors)

    header, body = path.read_bytes().split(b"end_header\n", 1)
    lines = header.decode("ascii").splitlines()
    assert lines[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 50"]
    props = [line.split()[1:] for line in lines[3:]]
    expected = [["float", "x"], ["float", "y"], ["float", "z"]]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if with_colors:
        expected += [["uchar", "red"], ["uchar", "green"], ["uchar", "blue"]]
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    assert props == expected
    vertex = np.frombuffer(body, dtype=fields)
    assert len(vertex) == 50
    np.testing.assert_array_equal(np.column_stack([vertex["x"], vertex["y"], vertex["z"]]), points.astype(np.float32))
    if with_colors:
        np.testing.assert_array_equal(np.column_stack([vertex["red"], vertex["green"], vertex["blue"]]), colors)


# ICP and voxel labels


def _wavy_surface(rng, n=6000):
    """A curved patch with structure in every direction (ICP needs more than a plane)."""
    xy = rng.uniform(-0.1, 0.1, (n, 2))
    z = 0.02 * np.sin(30 * xy[:, 0]) + 0.015 * np.cos(25 * xy[:, 1]) + 0.2
    return np.column_stack([xy, z])


def _rigid(deg_axis, deg, shift):
    T = np.eye(4)
    T[:3, :3] = rot(deg_axis, deg)
    T[:3, 3] = shift
    return T


@pytest.mark.parametrize("point_to_plane", [True, False])
def test_icp_recovers_a_known_rigid_motion(point_to_plane):
    from analysis.cloud import icp

    rng = np.random.default_rng(10)
    target = _wavy_surface(rng)
    truth = _rigid([0.3, -0.2, 1.0], 4.0, [0.006, -0.004, 0.003])
    source = transform(target[rng.permutation(len(target))[:4000]], np.linalg.inv(truth))
    T, info = icp(source, target, point_to_plane=point_to_plane, tolerance=1e-9)
    np.testing.assert_allclose(T, truth, atol=2e-4)
    assert info["rms"] < 1e-4 and info["iterations"] < 1000


def test_icp_with_partial_overlap_and_noise():
    """Half the source has no partner in the target: the trimming keeps it from pulling."""
    from analysis.cloud import icp

    rng = np.random.default_rng(11)
    surface = _wavy_surface(rng, 12000)
    target = surface[surface[:, 0] < 0.03]
    source = surface[surface[:, 0] > -0.03] + rng.normal(0, 0.0005, (int((surface[:, 0] > -0.03).sum()), 3))
    truth = _rigid([0, 0, 1], 3.0, [0.004, 0.002, 0.0])
    T, _ = icp(transform(source, np.linalg.inv(truth)), target, tolerance=1e-9)
    probe = np.array([[0.1, 0.1, 0.2], [-0.1, 0.1, 0.2], [0.1, -0.1, 0.2]])
    assert np.abs(transform(probe, T) - transform(probe, truth)).max() < 0.0015


def test_icp_turntable_mode_solves_angle_and_axis_shift_only():
    from analysis.cloud import icp

    rng = np.random.default_rng(12)
    target = _wavy_surface(rng)
    truth = _rigid([0, 0, 1], -2.5, [0.005, -0.003, 0.0])
    T, _ = icp(transform(target, np.linalg.inv(truth)), target, turntable=True, tolerance=1e-9)
    np.testing.assert_allclose(T, truth, atol=2e-4)
    assert T[2, 3] == 0.0 and np.allclose(T[2, :3], [0, 0, 1]) and np.allclose(T[:3, 2], [0, 0, 1])


def test_icp_needs_points():
    from analysis.cloud import icp

    with pytest.raises(ValueError, match="at least 6"):
        icp(np.zeros((3, 3)), np.zeros((100, 3)))


def test_alignment_error_caps_missing_partners():
    from analysis.cloud import alignment_error

    target = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    source = np.array([[0.0, 0, 0.001], [5.0, 0, 0]])
    assert alignment_error(source, target, cap=0.01) == pytest.approx((0.001 + 0.01) / 2)


def test_voxel_labels_are_the_majority_in_voxel_order():
    from analysis.cloud import voxel_labels

    size = 0.01
    points = np.array([[0.001, 0, 0], [0.002, 0, 0], [0.003, 0, 0], [0.015, 0, 0], [0.016, 0, 0], [0.031, 0, 0]])
    labels = np.array([10, 11, 11, 4, 4, 12])
    out = voxel_labels(points, size, labels)
    centres, _ = voxel_downsample(points, size)
    assert len(out) == len(centres)
    expected = {0: 11, 1: 4, 3: 12}  # voxel index along x -> majority label
    for c, lab in zip(centres, out):
        assert lab == expected[int(c[0] // size)]
