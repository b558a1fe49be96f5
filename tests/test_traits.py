"""Plant traits against answers known from geometry."""

import csv
import math

import numpy as np
import pytest

from analysis.traits import (
    LeafSurface,
    Trait,
    convex_hull_volume,
    leaf_angle_distribution,
    leaf_area,
    mean_tilt_angle,
    plant_height,
    write_traits_csv,
)


def rot_x(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def place(uv, tilt_deg, noise=0.0, rng=None, azimuth_deg=35.0, offset=(0.1, -0.05, 0.3)):
    """Flat (u, v) samples as a leaf tilted by tilt_deg, with Gaussian noise along its normal."""
    w = rng.normal(0, noise, len(uv)) if noise else np.zeros(len(uv))
    return np.column_stack([uv, w]) @ (rot_z(azimuth_deg) @ rot_x(tilt_deg)).T + offset


def grid(nu, nv, spacing):
    """Points of an nu x nv grid: Pick's theorem makes the corrected mesh area nu * nv * spacing^2."""
    u, v = np.meshgrid(np.arange(nu) * spacing, np.arange(nv) * spacing, indexing="ij")
    return np.column_stack([u.ravel(), v.ravel()])


# plant height and hull volume


def test_plant_height_of_a_cylinder_ignores_a_few_strays():
    rng = np.random.default_rng(0)
    n, radius, height = 20000, 0.03, 0.25
    angle, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.1, 0.1 + height, n)
    cylinder = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), z])
    strays = np.array([[0, 0, 1.0]] * 4 + [[0, 0, -1.0]] * 4)
    points = np.vstack([cylinder, strays])
    # the 6th point from either end of 20000 uniform heights is ~6/20000 * H = 0.08 mm inside
    assert plant_height(points) == pytest.approx(height, abs=0.0005)
    assert plant_height(points, ignore_extremes=0) == pytest.approx(2.0)


def test_plant_height_of_a_sampled_box_is_exact():
    xs, ys, zs = np.linspace(0, 0.2, 11), np.linspace(0, 0.1, 6), np.linspace(0.05, 0.35, 16)
    box = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)
    assert plant_height(box) == pytest.approx(0.3, abs=1e-12)


def test_convex_hull_volume_of_a_cube_is_exact():
    rng = np.random.default_rng(1)
    side = 0.2
    corners = np.array(np.meshgrid(*[[0, side]] * 3)).reshape(3, -1).T
    faces = rng.uniform(0, side, (3000, 3))
    axis = rng.integers(0, 3, 3000)
    faces[np.arange(3000), axis] = rng.choice([0.0, side], 3000)  # on the faces
    assert convex_hull_volume(np.vstack([faces, corners])) == pytest.approx(side**3, rel=1e-12)


def test_convex_hull_volume_of_a_sphere_has_the_inscribed_polytope_deficit():
    # N well spread points on a sphere: the hull misses about sqrt(3) pi / N of the volume
    # (equilateral facets; the Fibonacci lattice's slightly uneven ones miss a few % more)
    n, radius = 2000, 0.1
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    sphere = radius * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    deficit = 1 - convex_hull_volume(sphere) / (4 / 3 * math.pi * radius**3)
    assert 1.0 < deficit / (math.sqrt(3) * math.pi / n) < 1.15


# leaf surfaces


def test_leaf_surface_of_a_noisy_tilted_rectangle():
    rng = np.random.default_rng(2)
    uv = rng.uniform([-0.05, -0.025], [0.05, 0.025], (10000, 2))
    leaf = LeafSurface(place(uv, 30, noise=0.001, rng=rng))

    assert leaf.area == pytest.approx(0.1 * 0.05, rel=0.02)
    assert leaf.tilt_deg == pytest.approx(30, abs=1)
    true_normal = rot_z(35) @ rot_x(30) @ [0, 0, 1]
    off_plane = (leaf.vertices - [0.1, -0.05, 0.3]) @ true_normal
    assert np.std(off_plane) < 0.0002  # the 1 mm noise is smoothed away
    assert np.all(leaf.triangle_normals @ true_normal > 0.999)
    np.testing.assert_allclose(leaf.triangle_areas.sum(), leaf.mesh_area)


def test_leaf_surface_ignores_stray_points_off_the_surface():
    rng = np.random.default_rng(3)
    uv = rng.uniform([-0.05, -0.025], [0.05, 0.025], (10000, 2))
    points = place(uv, 30, noise=0.001, rng=rng)
    strays = place(rng.uniform([-0.04, -0.02], [0.04, 0.02], (100, 2)), 30) + rng.choice([-1, 1], (100, 1)) * [
        0.0,
        0.0,
        0.02,
    ]
    leaf = LeafSurface(np.vstack([points, strays]))
    assert leaf.outlier_count >= 100
    assert leaf.area == pytest.approx(0.005, rel=0.02)
    assert leaf.tilt_deg == pytest.approx(30, abs=1)


def test_leaf_surface_of_an_ellipse():
    rng = np.random.default_rng(4)
    a, b, n = 0.06, 0.025, 10000
    radius, angle = np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    uv = np.column_stack([a * radius * np.cos(angle), b * radius * np.sin(angle)])
    leaf = LeafSurface(place(uv, 55, noise=0.001, rng=rng))
    assert leaf.area == pytest.approx(math.pi * a * b, rel=0.02)
    assert leaf.tilt_deg == pytest.approx(55, abs=1)


def test_leaf_surface_keeps_a_hole_open():
    rng = np.random.default_rng(5)
    uv = rng.uniform([-0.05, -0.025], [0.05, 0.025], (12000, 2))
    uv = uv[~(np.abs(uv) < 0.01).all(axis=1)]  # a 2 x 2 cm hole
    leaf = LeafSurface(place(uv, 20, noise=0.0005, rng=rng))
    assert leaf.area == pytest.approx(0.005 - 0.0004, rel=0.02)


def test_leaf_surface_of_a_bent_strip():
    # a strip of arc length 10 cm and width 4 cm wrapped on a horizontal cylinder of radius 10 cm,
    # crest on top: the tilt at arc angle theta is |theta|, uniform over [0, 28.6] deg
    rng = np.random.default_rng(6)
    n, radius, length, width = 20000, 0.1, 0.1, 0.04
    theta = rng.uniform(-length / 2, length / 2, n) / radius
    r = radius + rng.normal(0, 0.001, n)  # noise across the surface
    x = rng.uniform(-width / 2, width / 2, n)
    leaf = LeafSurface(np.column_stack([x, r * np.sin(theta), r * np.cos(theta)]))
    assert leaf.area == pytest.approx(length * width, rel=0.02)
    assert leaf.tilt_deg == pytest.approx(math.degrees(length / radius) / 4, abs=1)


def test_area_correction_is_exact_on_a_grid():
    leaf = LeafSurface(place(grid(60, 30, 0.001), 40, rng=None))
    assert leaf.mesh_area == pytest.approx(59 * 29 * 1e-6, rel=1e-9)  # stops at the outer points
    assert leaf.area == pytest.approx(60 * 30 * 1e-6, rel=1e-9)  # each point owns 1 mm2
    assert leaf.tilt_deg == pytest.approx(40, abs=1e-6)


def test_too_few_points_is_an_error():
    with pytest.raises(ValueError, match="at least 10"):
        LeafSurface(np.zeros((5, 3)))


# plant-level leaf traits


@pytest.fixture(scope="module")
def two_flat_leaves():
    small = LeafSurface(place(grid(20, 20, 0.001), 10, rng=None))
    big = LeafSurface(place(grid(40, 30, 0.001), 50, rng=None, offset=(0.3, 0.0, 0.2)))
    return small, big  # 4 and 12 cm2


def test_leaf_area_and_area_weighted_tilt(two_flat_leaves):
    assert leaf_area(two_flat_leaves) == pytest.approx(16e-4, rel=1e-9)
    assert mean_tilt_angle(two_flat_leaves) == pytest.approx((10 * 4 + 50 * 12) / 16, abs=1e-6)


def test_leaf_angle_distribution(two_flat_leaves):
    lad = leaf_angle_distribution(two_flat_leaves)
    assert len(lad) == 18 and list(lad)[0] == "lad_0_5" and list(lad)[-1] == "lad_85_90"
    assert sum(lad.values()) == pytest.approx(1.0)
    assert lad["lad_10_15"] == pytest.approx(0.25) and lad["lad_50_55"] == pytest.approx(0.75)
    assert leaf_angle_distribution(two_flat_leaves, bin_deg=30) == pytest.approx(
        {"lad_0_30": 0.25, "lad_30_60": 0.75, "lad_60_90": 0.0}
    )


def test_a_30_degree_plane_is_in_the_30_35_class():
    rng = np.random.default_rng(7)
    leaf = LeafSurface(place(rng.uniform(0, 0.05, (3000, 2)), 30))
    lad = leaf_angle_distribution([leaf])
    assert sum(lad.values()) == pytest.approx(1.0)
    assert lad["lad_30_35"] == pytest.approx(1.0)


def test_no_leaves_and_bad_classes():
    assert leaf_area([]) == 0.0
    assert math.isnan(mean_tilt_angle([]))
    assert all(math.isnan(v) for v in leaf_angle_distribution([]).values())
    with pytest.raises(ValueError, match="divide 90"):
        leaf_angle_distribution([], bin_deg=7)


def test_write_traits_csv(tmp_path):
    traits = [
        Trait("plant", "plant_height", 0.2512345678901, "m", "z range, 5 extreme points ignored"),
        Trait("plant/leaf_02", "leaf_area", 1.5e-3, "m2", "delaunay, cubic smoothing"),
    ]
    path = tmp_path / "traits.csv"
    write_traits_csv(path, traits)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["sample", "trait", "value", "unit", "method"]
    assert rows[1][:2] == ["plant", "plant_height"] and float(rows[1][2]) == 0.2512345678901
    assert rows[2] == ["plant/leaf_02", "leaf_area", "0.0015", "m2", "delaunay, cubic smoothing"]


# paper 004: half-density outline, leaf tests, leaf box, internodes, width


def test_half_density_outline_removes_in_plane_scatter():
    """Points of a 10 x 5 cm leaf scattered 1 mm within its plane: the outline spreads, the area reads high;
    the half-density contour of the blurred edge is the true edge."""
    rng = np.random.default_rng(20)
    uv = rng.uniform([-0.05, -0.025], [0.05, 0.025], (12000, 2)) + rng.normal(0, 0.001, (12000, 2))
    points = place(uv, 25, noise=0.0005, rng=rng)
    plain = LeafSurface(points)
    half = LeafSurface(points, edge_density=0.5)
    assert plain.area > 0.005 * 1.03
    assert half.area == pytest.approx(0.005, rel=0.015)


def test_leaf_test_accepts_a_leaf_and_rejects_stem_small_and_low_clusters():
    from analysis.traits import LeafTest, leaf_test

    rng = np.random.default_rng(21)
    leaf = place(rng.uniform([-0.06, -0.02], [0.06, 0.02], (3000, 2)), 30, offset=(0.1, 0, 0.25))
    angle, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(0.15, 0.30, 3000)
    stem = np.column_stack([0.004 * np.cos(angle), 0.004 * np.sin(angle), z])
    small = place(rng.uniform(-0.01, 0.01, (500, 2)), 30, offset=(0.1, 0, 0.25))
    low = place(rng.uniform([-0.06, -0.02], [0.06, 0.02], (3000, 2)), 30, offset=(0.1, 0, 0.02))
    test = LeafTest()
    assert leaf_test(leaf, 0.0, 0.3, test)["is_leaf"]
    assert not leaf_test(stem, 0.0, 0.3, test)["direction_ok"]
    assert not leaf_test(small, 0.0, 0.3, test)["size_ok"]
    assert not leaf_test(low, 0.0, 0.3, test)["position_ok"]
    assert leaf_test(low, 0.0, 0.3, LeafTest(position=0.05))["is_leaf"]


def test_obb_of_a_rotated_rectangle_is_exact():
    from analysis.traits import obb_length_width

    leaf = place(grid(121, 41, 0.001), 35)  # 0.12 x 0.04 m, tilted and turned
    length, width = obb_length_width(leaf)
    assert length == pytest.approx(0.12, abs=1e-9) and width == pytest.approx(0.04, abs=1e-9)


def test_internodes_along_the_principal_axis():
    from analysis.traits import internode_distances, principal_axis

    rng = np.random.default_rng(22)
    axis = rot_x(10) @ [0, 0, 1]
    body = np.outer(rng.uniform(0, 0.3, 5000), axis) + rng.normal(0, 0.01, (5000, 3))
    a = principal_axis(body)
    assert np.degrees(np.arccos(a @ axis)) < 1.0
    centres = np.outer([0.2, 0.05, 0.12], axis) + [0.03, -0.02, 0.0]  # unsorted, off the axis
    dist, order = internode_distances(centres, axis)
    np.testing.assert_allclose(dist, [0.07, 0.08], atol=1e-12)
    assert order.tolist() == [1, 2, 0]


def test_plant_width_and_leaf_base():
    from analysis.traits import leaf_base, plant_width

    ring = np.column_stack([0.1 * np.cos(np.linspace(0, 2 * np.pi, 721)), 0.1 * np.sin(np.linspace(0, 2 * np.pi, 721)),
                            np.linspace(0, 0.3, 721)])
    assert plant_width(ring) == pytest.approx(0.2, abs=1e-6)
    strip = np.column_stack([np.linspace(0.01, 0.1, 91), np.zeros(91), np.linspace(0.2, 0.25, 91)])
    base = leaf_base(strip, (0.0, 0.0), band=0.002)
    assert base[0] == pytest.approx(0.011, abs=1e-9)
