"""Canopy trait functions (analysis/canopy/geometry.py) on geometric objects with exact answers."""

import math

import numpy as np
import pytest

from analysis.canopy import geometry as canopy

F = 800.0
W, H = 320, 256
K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])


def pinhole_points(depth_fn, w=W, h=H, f=F):
    """Points map (camera frame) of a surface given as depth along each pixel ray: z = depth_fn(a, b)."""
    v, u = np.mgrid[0:h, 0:w].astype(float)
    a, b = (u - (w / 2 - 0.5)) / f, (v - (h / 2 - 0.5)) / f
    z = depth_fn(a, b)
    return np.stack([a * z, b * z, z], -1)


def tilted_plane(distance, tilt_deg):
    """Depth of a plane at `distance` on the axis, normal tilted by tilt_deg about the camera y axis."""
    t = math.tan(math.radians(tilt_deg))
    return lambda a, b: distance / (1 - t * a)


UP = np.array([0.0, 0.0, -1.0])  # camera looking straight down: up is towards the camera


def test_footprint_definition_matches_the_simulator():
    from hil_sim.canopy import footprint_corner_rays

    assert np.allclose(canopy.footprint_corner_rays(K, (W, H)), footprint_corner_rays(K, (W, H)))


def test_cross_section_of_an_untilted_pyramid():
    rays = canopy.footprint_corner_rays(K, (W, H), margin=0.1)
    expected = (0.8 * W) * (0.8 * H) / F**2  # the inset image rectangle at one metre
    assert canopy.cross_section_s1(rays, UP) == pytest.approx(expected, rel=1e-12)


def test_footprint_mask_without_rectification_is_the_inset_rectangle():
    P1 = np.hstack([K, np.zeros((3, 1))])
    m = canopy.footprint_mask(K, (W, H), P1, np.eye(3), margin=0.1)
    cols = np.arange(W)[(np.arange(W) >= 0.1 * W - 0.5) & (np.arange(W) <= 0.9 * W - 0.5)]
    rows = np.arange(H)[(np.arange(H) >= 0.1 * H - 0.5) & (np.arange(H) <= 0.9 * H - 0.5)]
    assert m.sum() == len(cols) * len(rows) and m[rows[0], cols[0]] and m[rows[-1], cols[-1]]
    assert m[H // 2, W // 2] and not m[0, 0] and not m[H - 1, W - 1]


def test_lai_of_a_horizontal_plane_filling_the_footprint_is_one_and_of_a_tilted_one_one_over_cos():
    P1 = np.hstack([K, np.zeros((3, 1))])
    fp = canopy.footprint_mask(K, (W, H), P1, np.eye(3))
    s1 = canopy.cross_section_s1(canopy.footprint_corner_rays(K, (W, H)), UP)
    for tilt in (0.0, 40.0):
        P = pinhole_points(tilted_plane(1.2, tilt))
        verts, faces = canopy.grid_mesh(P, np.ones((H, W), bool), step=1, focal_px=F)
        centre_px = np.stack(np.nonzero(np.ones((H, W), bool)), 1)[faces].mean(axis=1)
        inside = fp[np.floor(centre_px[:, 0]).astype(int), np.floor(centre_px[:, 1]).astype(int)]
        area, tilts, cent = canopy.triangle_areas_tilts(verts, faces[inside], UP)
        assert np.allclose(tilts, tilt, atol=1e-6)
        # the triangles' centres sample the footprint to half a pixel along its border
        assert canopy.lai(area, cent, UP, s1) == pytest.approx(1 / math.cos(math.radians(tilt)), rel=0.01)


def test_ground_plane_under_clutter_and_heights():
    rng = np.random.default_rng(0)
    n = np.array([0.05, -0.03, -1.0])
    n /= np.linalg.norm(n)
    xy = rng.uniform(-0.5, 0.5, (4000, 2))
    z = (1.4 + n[0] * xy[:, 0] + n[1] * xy[:, 1]) / -n[2]  # n . p = -1.4: the camera is 1.4 m above
    soil = np.column_stack([xy, z])
    clutter = soil[:1500] + 0.2 * n  # leaves 20 cm up (towards the camera)
    normal, d = canopy.ground_plane(np.concatenate([soil, clutter]))
    assert np.allclose(normal, n, atol=1e-3) and d == pytest.approx(1.4, abs=2e-3)
    assert np.allclose(canopy.heights(clutter, normal, d), 0.2, atol=3e-3)


def test_lowest_ground_plane_skips_a_crowded_false_plane_above_the_soil():
    rng = np.random.default_rng(1)
    soil = np.column_stack([rng.uniform(-0.5, 0.5, (3000, 2)), np.full(3000, 1.4)])
    false = np.column_stack([rng.uniform(-0.5, 0.5, (6000, 2)), np.full(6000, 1.2)])  # more points, 20 cm up
    normal, d = canopy.ground_plane(np.concatenate([soil, false]))
    assert d == pytest.approx(1.2, abs=0.005)  # the plain RANSAC takes the crowded plane
    normal, d = canopy.lowest_ground_plane(np.concatenate([soil, false]))
    assert d == pytest.approx(1.4, abs=0.005)


def test_height_percentiles_of_a_uniform_field():
    h = np.linspace(0.0, 1.0, 100_001)
    p = canopy.height_percentiles(np.concatenate([h, [np.nan]]))
    assert p["canopy_height_p50"] == pytest.approx(0.5) and p["canopy_height_p75"] == pytest.approx(0.75)
    assert p["canopy_height_p95"] == pytest.approx(0.95) and p["canopy_height_sd"] == pytest.approx(1 / math.sqrt(12), rel=1e-4)


def test_spike_top_height_is_the_mean_of_each_objects_95th_percentile():
    hm = np.full((60, 60), np.nan)
    mask = np.zeros((60, 60), bool)
    hm[5:15, 5:25] = np.linspace(0.4, 0.5, 200).reshape(10, 20)
    mask[5:15, 5:25] = True
    hm[30:50, 30:40] = 0.6
    mask[30:50, 30:40] = True
    mask[55, 55] = True  # a speck: too small to be a spike
    hm[55, 55] = 2.0
    mean, count = canopy.spike_top_height(hm, mask, min_pixels=10)
    expected = (np.percentile(np.linspace(0.4, 0.5, 200), 95) + 0.6) / 2
    assert count == 2 and mean == pytest.approx(expected)


def test_grid_mesh_cuts_giant_triangles_between_two_leaves():
    def two_levels(a, b):
        return np.where(a < 0, 1.0, 1.1)  # a 10 cm step between the halves

    P = pinhole_points(two_levels)
    verts, faces = canopy.grid_mesh(P, np.ones((H, W), bool), step=2, focal_px=F)
    t = verts[faces]
    assert (np.ptp(t[:, :, 2], axis=1) < 1e-9).all()  # no triangle spans the step
    assert len(faces) == 2 * ((H // 2 - 1) * (W // 2 - 1)) - 2 * (H // 2 - 1)


def test_local_plane_tilts_recover_plane_tilts_and_reject_depth_steps():
    gray = np.full((H, W), 128, np.uint8)
    for tilt in (0.0, 15.0, 45.0, 60.0):
        P = pinhole_points(tilted_plane(1.0, tilt))
        t, a, size = canopy.local_plane_tilts(P, np.ones((H, W), bool), gray, UP, F, (30, 20, 10), 5)
        assert size == 30 and len(t) == (H // 30) * (W // 30)
        assert np.allclose(t, tilt, atol=1e-6)
        expected = (30 / F) ** 2  # ROI area on the plane ~ (size * Z / f)^2 / cos(incidence)
        assert np.median(a) == pytest.approx(expected / math.cos(math.radians(tilt)), rel=0.1)
    P = pinhole_points(lambda a, b: np.where(a < 0.0, 1.0, 1.05))
    t, _, _ = canopy.local_plane_tilts(P, np.ones((H, W), bool), gray, UP, F, (30,), 1)
    assert np.allclose(t, 0.0, atol=1e-6)  # the ROIs across the step are dropped, the others are flat
    assert len(t) < (H // 30) * (W // 30)


def test_local_plane_tilts_avoid_canny_edges():
    gray = np.full((H, W), 60, np.uint8)
    gray[:, W // 2:] = 200  # an edge down the middle
    P = pinhole_points(tilted_plane(1.0, 30.0))
    t, _, _ = canopy.local_plane_tilts(P, np.ones((H, W), bool), gray, UP, F, (32,), 1, canny=(40, 100))
    assert len(t) == (H // 32) * (W // 32) - (H // 32)  # the column of ROIs holding the edge is out
    t, _, _ = canopy.local_plane_tilts(P, np.ones((H, W), bool), gray, UP, F, (32,), 1, canny=None)
    assert len(t) == (H // 32) * (W // 32)  # no edge rule: a texture edge on one plane drops nothing
    assert np.allclose(t, 30.0, atol=1e-6)


def test_leaf_angle_distribution_and_weighted_mean():
    lad = canopy.leaf_angle_distribution(np.array([2.0, 7.0, 7.5, 90.0]), np.array([1.0, 1.0, 2.0, 4.0]))
    assert len(lad) == 18 and sum(lad.values()) == pytest.approx(1)
    assert lad["lad_0_5"] == pytest.approx(1 / 8) and lad["lad_5_10"] == pytest.approx(3 / 8)
    assert lad["lad_85_90"] == pytest.approx(0.5)
    assert canopy.weighted_mean(np.array([10.0, 40.0]), np.array([3.0, 1.0])) == pytest.approx(17.5)


def test_lai_from_the_gap_fraction_inverts_beer_lambert():
    g, lai = 0.6, 2.3
    assert canopy.lai_from_gap_fraction(math.exp(-g * lai), g) == pytest.approx(lai)
    assert np.isfinite(canopy.lai_from_gap_fraction(0.0, g, n_pixels=1000))


def test_highest_point_ignores_a_stray_point_above_the_canopy():
    rng = np.random.default_rng(2)
    # a canopy surface 1 m below the camera (height 0.4 above a ground at 1.4 m), a cone rising to 0.55 m
    xy = rng.uniform(-0.3, 0.3, (20000, 2))
    r = np.hypot(*xy.T)
    h = 0.4 + np.clip(0.15 - r, 0, None)
    pts = np.column_stack([xy, 1.4 - h])
    stray = np.array([[0.2, 0.2, 1.4 - 0.9]])  # a mismatch 0.9 m up
    top = canopy.highest_point(np.concatenate([pts, stray]), UP, 1.4)
    assert top == pytest.approx(0.55, abs=0.01)


def test_highest_point_keeps_a_thin_tip_joined_to_the_canopy_and_takes_its_highest_point():
    # a dense canopy surface at 0.40 m (ground 1.4 m below the camera), a leaf tip rising from it as a thin
    # column of points every 2 mm up to 0.47 m (its voxels are far sparser than the surface's, so the 1 sigma
    # rule removes them), and a small stray blob at 0.60 m joined to nothing
    g = np.arange(-0.15, 0.15, 0.002)
    x, y = np.meshgrid(g, g)
    surface = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 1.4 - 0.40)])
    h_tip = np.arange(0.402, 0.4700001, 0.002)
    tip = np.column_stack([np.full(len(h_tip), 0.0031), np.full(len(h_tip), 0.0047), 1.4 - h_tip])
    stray = np.array([[0.05, 0.05, 1.4 - 0.60], [0.051, 0.05, 1.4 - 0.601], [0.05, 0.052, 1.4 - 0.599]])
    pts = np.concatenate([surface, tip, stray])
    assert canopy.highest_point(pts, UP, 1.4) == pytest.approx(1.4 - (1.4 - 0.47), abs=1e-12)
    # the same tip cut off from the surface (a 3 cm gap) is a separate removed group: it goes
    cut = tip[h_tip > 0.43]
    assert canopy.highest_point(np.concatenate([surface, cut, stray]), UP, 1.4) == pytest.approx(0.40, abs=1e-12)


def test_smooth_disparity_ignores_invalid_pixels():
    d = np.full((40, 40), 50.0, np.float32)
    valid = np.ones_like(d, bool)
    valid[:, :19] = False  # a hole on the left: its garbage must not leak into the median
    d[:, :19] = 0.0
    s = canopy.smooth_disparity(d, valid, 5)
    assert np.isnan(s[:, :19]).all() and np.allclose(s[:, 19:], 50.0)


def test_leaf_area_from_the_gap_profile_weights_each_layer_by_its_cross_section():
    g, s1, d = 0.6, 0.4, 1.5
    # one layer at 0.3 m over 70 % of the rays: LAI -ln(0.3) / G, all of it 1.2 m below the camera
    area, lai = canopy.leaf_area_from_gap_profile(np.full(700, 0.3), 300, g, s1, d)
    assert lai == pytest.approx(-math.log(0.3) / g)
    assert area == pytest.approx(lai * s1 * (d - 0.3) ** 2)
    # two layers: a top one at 0.4 m stops 40 % of the rays, a lower one at 0.1 m half of the rest
    h = np.concatenate([np.full(400, 0.4), np.full(300, 0.1), [np.nan] * 0])
    area, lai = canopy.leaf_area_from_gap_profile(h, 300, g, s1, d)
    top, low = -math.log(0.6) / g, (math.log(0.6) - math.log(0.3)) / g
    assert lai == pytest.approx(top + low)
    assert area == pytest.approx(top * s1 * (d - 0.4) ** 2 + low * s1 * (d - 0.1) ** 2)
    # rays with an unknown height count as plant, at the heights of the others
    area_nan, lai_nan = canopy.leaf_area_from_gap_profile(np.concatenate([h, [np.nan] * 700]), 600, g, s1, d)
    assert lai_nan == pytest.approx(lai) and area_nan == pytest.approx(area, rel=1e-3)
