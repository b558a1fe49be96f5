"""Row traits (analysis/row/geometry.py) and the row analysis's steps on geometric objects with exact answers."""

import math

import numpy as np
import pytest

from analysis.row import geometry as row
from analysis.row.voxels import segment_points, voxelize

FLAT = row.GroundPlane(np.array([0.0, 0.0, 1.0]), 0.0)


def tilted_ground(deg=10.0, offset=0.05):
    n = np.array([math.sin(math.radians(deg)), 0.0, math.cos(math.radians(deg))])
    return row.GroundPlane(n, -offset)


def box_points(lo, hi, n=20):
    g = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)


def test_height_is_above_the_ground_plane_even_when_it_is_tilted():
    g = tilted_ground(12.0, 0.05)
    pts = box_points((0, 0, 0), (0.2, 0.3, 0.5))
    expected = (pts @ g.normal + g.d).max()
    assert row.plant_height(pts, g, ignore_extremes=0) == pytest.approx(expected, abs=1e-12)
    # a few strays above the top are skipped
    strays = np.array([[0.1, 0.1, 3.0]] * 3)
    assert row.plant_height(np.vstack([pts, strays]), FLAT, ignore_extremes=3) == pytest.approx(0.5, abs=1e-12)


def test_width_is_the_extent_across_the_row():
    pts = box_points((-0.4, 0.5, 0.0), (0.4, 0.72, 0.6))  # 0.8 m along the row, 0.22 m across
    assert row.plant_width(pts, FLAT, ignore_extremes=0) == pytest.approx(0.22, abs=1e-12)
    assert FLAT.across((1.0, 0.0, 0.0)) @ np.array([0.0, 1.0, 0.0]) == pytest.approx(1.0)


def test_hull_volume_of_a_box_and_of_a_tetrahedron():
    assert row.convex_hull_volume(box_points((0, 0, 0), (0.1, 0.2, 0.3), 7)) == pytest.approx(0.006, rel=1e-12)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    assert row.convex_hull_volume(tet) == pytest.approx(1 / 6, rel=1e-12)


def test_grid_mesh_area_of_a_tilted_plane_is_exact():
    h, w, step = 30, 40, 0.002
    v, u = np.mgrid[0:h, 0:w] * step
    ang = math.radians(35)
    grid = np.stack([u, v * math.cos(ang), v * math.sin(ang)], -1)  # plane tilted 35 deg about x
    valid = np.ones((h, w), bool)
    expected = (w - 1) * (h - 1) * step * step
    assert row.grid_mesh_area(grid, valid, 0.01) == pytest.approx(expected, rel=1e-12)
    # a missing pixel removes exactly the two triangles touching it in each of its cells... here a corner
    valid[0, 0] = False
    assert row.grid_mesh_area(grid, valid, 0.01) == pytest.approx(expected - 0.5 * step * step, rel=1e-12)


def test_grid_mesh_drops_triangles_across_a_depth_jump_and_weights_the_stem():
    h, w, step = 10, 20, 0.002
    v, u = np.mgrid[0:h, 0:w] * step
    depth = np.where(np.arange(w) < 10, 0.5, 0.6)[None, :].repeat(h, 0)  # two fronto-parallel sheets
    grid = np.stack([u, v, depth], -1)
    valid = np.ones((h, w), bool)
    sheet = 9 * (h - 1) * step * step
    assert row.grid_mesh_area(grid, valid, 0.01) == pytest.approx(2 * sheet, rel=1e-12)
    weights = np.ones((h, w))
    weights[:, :10] = 2.0
    assert row.grid_mesh_area(grid, valid, 0.01, weights) == pytest.approx(3 * sheet, rel=1e-12)


def test_mls_projection_removes_noise_across_a_surface():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 0.1, (3000, 2))
    z = 0.3 * xy[:, 0] + rng.normal(0, 0.001, len(xy))
    pts = np.c_[xy, z]
    smooth = row.mls_project(pts, k=24)
    n = np.array([-0.3, 0.0, 1.0]) / math.hypot(0.3, 1.0)
    before, after = np.std(pts @ n), np.std(smooth @ n)
    assert after < before / 3


def test_ransac_line_finds_the_line_among_outliers():
    rng = np.random.default_rng(1)
    d = np.array([0.3, -0.2, 0.93])
    d /= np.linalg.norm(d)
    t = rng.uniform(0, 0.1, 400)
    on = np.array([0.1, 0.5, 0.2]) + t[:, None] * d + rng.normal(0, 0.001, (400, 3))
    off = rng.uniform(-0.1, 0.3, (100, 3)) + [0.1, 0.5, 0.2]
    ln = row.fit_line_ransac(np.vstack([on, off]), threshold=0.005, iterations=300, rng=0)
    assert math.degrees(math.acos(abs(ln.direction @ d))) < 1.0
    assert 0.78 < ln.score < 0.84  # 400 of 500, plus the few outliers that land near the line
    assert ln.distance(on).max() < 0.006
    exact = row.fit_line_ransac(np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 2.0]]), rng=0)
    assert abs(exact.direction[2]) == pytest.approx(1.0) and exact.score == 1.0


def test_leaf_angle_is_the_supplement_of_the_triplet_angle():
    up = np.array([0.0, 0.0, 1.0])
    for deg in (5, 30, 60, 89, 120):
        a = math.radians(deg)
        midrib = np.array([math.sin(a) * math.cos(1.0), math.sin(a) * math.sin(1.0), math.cos(a)])
        assert row.leaf_angle_deg(up, 0.2 * midrib) == pytest.approx(deg, abs=1e-9)
        # paper 002's triplet: the supplement of angle MCS, with S below C
        c, m, s = np.zeros(3), 0.1 * midrib, -0.04 * up
        cos_mcs = (m - c) @ (s - c) / (np.linalg.norm(m - c) * np.linalg.norm(s - c))
        assert 180 - math.degrees(math.acos(cos_mcs)) == pytest.approx(deg, abs=1e-9)


def test_ray_meets_the_stem_axis_at_the_collar_height():
    origin = np.array([0.0, 0.0, 0.5])
    axis_point, e = np.array([0.1, 0.55, 0.0]), np.array([0.0, 0.0, 1.0])
    collar = np.array([0.1, 0.55, 0.23])
    p = row.ray_line_closest(origin, collar - origin, axis_point, e)
    np.testing.assert_allclose(p, collar, atol=1e-12)
    assert row.ray_line_distance(origin, (collar - origin)[None], axis_point, e)[0] == pytest.approx(0.0, abs=1e-12)


def test_a_line_leaving_a_cylinder_crosses_its_surface_at_the_collar():
    axis = row.Line3D(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.ones(1, bool), 1.0)
    r, h, a = 0.01, 0.2, math.radians(40)
    collar = np.array([r, 0.0, h])
    d = np.array([math.sin(a), 0.0, math.cos(a)])
    line = row.Line3D(collar + 0.05 * d, d, np.ones(1, bool), 1.0)
    np.testing.assert_allclose(row.line_meets_cylinder(line, axis, r), collar, atol=1e-12)


def cylinder_edge_rays(origin, centre, r):
    """The two rays from origin tangent to a vertical cylinder (exact), at the origin's height."""
    v = centre[:2] - origin[:2]
    dist = np.linalg.norm(v)
    half = math.asin(r / dist)
    base = math.atan2(v[1], v[0])
    return [np.array([math.cos(base + s * half), math.sin(base + s * half), 0.0]) for s in (-1, 1)]


@pytest.mark.parametrize("centre_x", [0.0, 0.35])  # on the optical axis and far off it (wide-angle lens)
def test_stem_radius_from_silhouette_rays_is_exact(centre_x):
    origin = np.array([0.0, 0.0, 0.0])
    centre, r = np.array([centre_x, 0.55, 0.0]), 0.0115
    left, right = cylinder_edge_rays(origin, centre, r)
    towards = (centre - origin) / np.linalg.norm(centre - origin)
    front = row.Line3D(centre - r * towards, np.array([0.0, 0.0, 1.0]), np.ones(1, bool), 1.0)  # the front line
    got = row.stem_radius_from_edges(origin, left[None], right[None], front)
    assert got == pytest.approx(r, rel=1e-6)
    axis = row.stem_axis(front, r, origin)
    np.testing.assert_allclose(axis.point[:2], centre[:2], atol=1e-12)


def test_silhouette_half_widths_ignore_a_leaf_touching_one_side():
    mask = np.zeros((20, 60), bool)
    mask[:, 22:39] = True  # a stem 17 px wide, centre column 30: 8.5 px either side of the centre pixel's middle
    mask[3:7, 39:55] = True  # a leaf touching its right side in 4 of 20 rows
    mask[12:14, 5:22] = True  # and its left side in 2
    assert row.run_around(mask[0], 30) == (22, 38) and row.run_around(mask[0], 10) is None
    hl, hr = row.silhouette_half_widths(mask, range(20), [30] * 20)
    assert (hl, hr) == (8.5, 8.5)


def test_segment_sampling_and_voxel_map():
    P = np.full((50, 60, 3), np.nan)
    P[20, 10:50] = np.c_[np.arange(40) * 0.001, np.zeros(40), np.full(40, 0.5)]
    pts, t, uv = segment_points(P, (10, 20), (49, 20), 0.0, 1.0, 1)
    assert len(pts) == 40 and np.all(uv[:, 1] == 20) and t.min() >= 0 and t.max() <= 1
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 0.05, (1000, 3))
    vox, cent = voxelize(p, 0.01)
    assert len(cent) == 125
    np.testing.assert_allclose(cent[vox], np.floor(p / 0.01) * 0.01 + 0.005, atol=0.005)
    for k in range(len(cent)):
        np.testing.assert_allclose(cent[k], p[vox == k].mean(axis=0))


def test_regrow_brings_back_a_thin_tip_but_not_a_stray():
    """The outlier filter rejects a leaf tip one voxel wide along with a stray; regrow returns the tip only."""
    from analysis import cloud
    from analysis.row.voxels import regrow

    blade = box_points((0.0, 0.0, 0.0), (0.2, 0.2, 0.01), n=21)[:, :3]  # 1 cm grid, two layers deep
    tip = np.stack([np.full(15, 0.1), np.full(15, 0.1), 0.02 + 0.01 * np.arange(15)], -1)  # 15 cm up, 1 voxel wide
    stray = np.array([[0.1, 0.1, 0.40], [0.11, 0.1, 0.40]])
    V = np.vstack([blade, tip, stray])
    keep = cloud.statistical_outlier_mask(V, 50, 1.0)
    is_tip = np.r_[np.zeros(len(blade), bool), np.ones(len(tip), bool), np.zeros(2, bool)]
    assert not keep[is_tip].all() and not keep[-2:].any()  # the filter took (part of) the tip and the stray
    grown = regrow(V, keep, 0.018, 20)
    assert grown[is_tip].all() and not grown[-2:].any()
    assert grown[keep].all()  # nothing kept is lost
    assert not regrow(V, keep, 0.018, 3)[is_tip].all()  # a few steps grow a few voxels only


def test_views_combine_to_the_highest_but_one_with_enough_views():
    from analysis.row.selection import _extreme

    assert _extreme([0.5], 1) == 0.5
    assert _extreme([0.5, 0.7, 0.6], 1) == 0.7  # 3 views: the highest
    assert _extreme([0.5, 0.9, 0.6, 0.7], 1) == 0.7  # 4 views: one neighbour's leaf in one view does not count
    assert _extreme([0.5, 0.9, 0.6, 0.7], 0) == 0.9


def test_a_leaf_top_raises_the_height_over_the_views_but_not_far():
    from analysis.row.selection import height_over_views
    from analysis.row.settings import RowSettings

    s = RowSettings(leaf_top_max_rise=0.2, top_min_from_stem_m=0.1, views_skip_highest=1)
    # (height, pair, plant, top's distance from the stem): pair 2's view has a neighbour's leaf
    views = [(0.60, 0, 0, 0.2), (0.58, 1, 0, 0.3), (0.75, 2, 1, 0.25), (0.50, 3, 0, 0.2)]
    assert height_over_views(views, [], s) == (0.60, 0, 0)
    assert height_over_views(views, [(0.70, 1, 0)], s) == (0.70, 1, 0)  # a top the views' paths missed
    assert height_over_views(views, [(0.80, 3, 0), (0.62, 1, 0)], s) == (0.62, 1, 0)  # 0.80: a strayed path
    no_limit = RowSettings(leaf_top_max_rise=-1.0, top_min_from_stem_m=0.1)
    assert height_over_views(views, [(0.80, 3, 0)], no_limit) == (0.80, 3, 0)
    assert height_over_views(views[:2], [(0.55, 1, 0)], s) == (0.60, 0, 0)  # 2 views: the highest


def test_only_a_leaf_from_high_enough_up_the_stem_gives_the_top():
    from analysis.row.selection import height_over_views
    from analysis.row.settings import RowSettings

    s = RowSettings(leaf_top_max_rise=0.2, leaf_top_min_node=0.4, views_skip_highest=0)
    views = [(0.60, 0, 0, 0.2), (0.55, 1, 0, 0.3)]
    low, high = (0.66, 1, 0, 0.10), (0.64, 0, 0, 0.30)  # (top, pair, plant, collar height)
    assert height_over_views(views, [low], s) == (0.60, 0, 0)  # a collar at 10 cm of 60: a strayed path
    assert height_over_views(views, [low, high], s) == (0.64, 0, 0)
    assert height_over_views(views, [(0.66, 1, 0, 0.25)], s) == (0.66, 1, 0)  # over 40 % of 0.60 up: it counts
    assert height_over_views(views, [low], RowSettings(leaf_top_max_rise=0.2, leaf_top_min_node=0.0,
                                                       views_skip_highest=0)) == (0.66, 1, 0)


def test_a_view_whose_top_is_over_the_stem_gives_no_height_unless_all_do():
    from analysis.row.selection import height_over_views
    from analysis.row.settings import RowSettings

    s = RowSettings(top_min_from_stem_m=0.1)
    over_stem = [(0.72, 0, 0, 0.03), (0.55, 1, 0, 0.0)]  # a neighbour's leaf over the stem; the whorl
    assert height_over_views(over_stem + [(0.64, 2, 0, 0.2)], [], s) == (0.64, 2, 0)
    assert height_over_views(over_stem, [], s) == (0.72, 0, 0)  # every view's top is over the stem
    assert height_over_views(over_stem + [(0.64, 2, 0, math.nan)], [], s) == (0.64, 2, 0)  # unknown: it counts
    assert height_over_views(over_stem, [], RowSettings(top_min_from_stem_m=0.0)) == (0.72, 0, 0)


def test_the_top_point_is_where_the_height_is_measured():
    ground = row.GroundPlane(np.array([0.0, 0.0, 1.0]), 0.0)
    rng = np.random.default_rng(3)
    pts = rng.uniform([-0.3, 0.4, 0.0], [0.3, 0.6, 0.7], (500, 3))
    top = row.top_point(pts, ground)
    assert ground.height(top[None])[0] == pytest.approx(row.plant_height(pts, ground))
    assert sum(pts[:, 2] > top[2]) == 5


def test_a_view_cutting_a_plant_at_the_side_gives_its_height_only_well_below_its_top():
    """A plant in a 100 px wide image: a stem column and a blade rising from it to 0.60 m at column 50. A
    blade leaving the image's side low down still shows the top; one leaving near the top might climb out of
    view, and a plant cut by the top edge has no top at all."""
    from analysis.row.voxels import height_cut_at_sides

    rows = np.arange(40, 100)
    cols = np.full(60, 50)
    hgt = np.linspace(0.60, 0.0, 60)  # image row 40 is the top

    def cut_at(r, h):  # one more pixel, at the image's right side, at row r and height h
        return np.append(rows, r), np.append(cols, 99), np.append(hgt, h)

    args = (4, 95, 4, 0.05)
    assert height_cut_at_sides(hgt, rows, cols, *args) == pytest.approx(hgt[5])  # not cut: 5 extremes skipped
    r, c, h = cut_at(80, 0.20)
    assert height_cut_at_sides(h, r, c, *args) == pytest.approx(hgt[5])
    r, c, h = cut_at(48, 0.52)  # cut 3 cm below the top
    assert height_cut_at_sides(h, r, c, *args) is None
    assert height_cut_at_sides(h, r, c, 4, 95, 4, 0.01) is not None
    assert height_cut_at_sides(hgt, rows - 38, cols, *args) is None  # the top edge cuts it
    r, c, h = cut_at(80, 0.20)
    assert height_cut_at_sides(h, r, c, 4, 95, 4, -1.0) is None  # off


def test_views_of_one_plant_merge_on_its_stem():
    """Two pairs see the two halves of a box-shaped plant from head positions 0.2 m apart (and 1 cm off in y, as
    a pair's pose error would put it): aligned on the stem, they make the whole box."""
    from analysis.row.pair import PairResult, PlantView
    from analysis.row.selection import _merged_points

    def view(x_stem, dy, half):
        pts = box_points((-0.1, 0.0, 0.0), (0.1, 0.1, 0.5), n=11)
        pts = pts[(pts[:, 0] <= 0) if half == 0 else (pts[:, 0] >= 0)] + [x_stem, dy, 0.0]
        line = row.Line3D(np.array([x_stem, 0.05 + dy, 0.1]), np.array([0.0, 0.0, 1.0]), np.ones(2, bool), 1.0)
        pv = PlantView(x_stem, abs(x_stem), True, {}, 0.01, line)
        return PairResult(0, [pv], [], {}, pts, np.zeros(len(pts), int))

    results = [view(0.1, 0.0, 0), view(-0.1, 0.01, 1)]
    whole = [(0.1, 0, 0), (0.1, 1, 0)]
    merged, own = _merged_points(results, whole, results[0].plants[0], 0, 0)
    assert len(own) == len(results[0].points)
    assert row.convex_hull_volume(merged) == pytest.approx(0.2 * 0.1 * 0.5, rel=1e-9)
    assert row.convex_hull_volume(own) == pytest.approx(0.1 * 0.1 * 0.5, rel=1e-9)


def arc_blade(centre_x, x0, e0_deg, kappa, length, width=0.05, y=0.55, z0=0.3, spacing=0.005):
    """Points of a blade leaving (x0, y, z0) along +x at elevation e0 and turning down at curvature kappa
    (a maize leaf's arch, in the vertical plane y = const), ``width`` wide across y; its midrib's (x, z)."""
    s = np.arange(0.0, length, spacing)
    elev = math.radians(e0_deg) - kappa * s
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(elev[:-1]) * spacing)])
    z = z0 + np.concatenate([[0.0], np.cumsum(np.sin(elev[:-1]) * spacing)])
    across = np.arange(-width / 2, width / 2 + 1e-9, spacing)
    pts = np.stack([np.repeat(x, len(across)), y + np.tile(across, len(x)), np.repeat(z, len(across))], -1)
    return pts, x, z


def test_tracing_a_leaf_reaches_the_top_of_its_arch_past_a_gap_and_a_crossing_blade():
    pts, x, z = arc_blade(0.0, 0.0, 60.0, 4.0, 0.5)
    hidden = (pts[:, 0] > x[30]) & (pts[:, 0] < x[30] + 0.035)  # a 3.5 cm stretch behind a nearer leaf
    # a neighbour's blade crossing it 6 cm nearer the camera, in a plane at 45 deg to it
    s = np.linspace(-0.2, 0.2, 81)
    cross = np.stack([0.12 + s * 0.7, 0.49 + s * 0.7, np.full_like(s, 0.42)], -1)
    cloud = np.vstack([pts[~hidden], cross])
    start = np.array([x[10], 0.55, z[10]])
    tangent = np.array([x[11] - x[10], 0.0, z[11] - z[10]])
    path = row.trace_leaf(cloud, start, tangent, lateral=np.array([0.0, 1.0, 0.0]))
    assert path[:, 2].max() == pytest.approx(z.max(), abs=0.01)  # the arch's top
    assert np.abs(path[:, 1] - 0.55).max() < 0.02  # it stayed on its own blade
    # without the blade beyond the start, it stops there
    alone = row.trace_leaf(pts[pts[:, 0] <= x[10]], start, tangent, lateral=np.array([0.0, 1.0, 0.0]))
    assert alone[:, 2].max() == pytest.approx(start[2], abs=0.011)


def test_an_echo_stem_beside_a_plant_in_one_pair_is_not_a_plant():
    """A leaf's upright base found as a second stem 4.7 cm from a plant's in one pair makes a track of its own
    (that pair's plant is taken); seen in one pair of six it is an echo and goes. A real neighbour 10 cm away,
    seen in about as many pairs, stays."""
    from analysis.row.pair import PairResult, PlantView
    from analysis.row.selection import _track_plants

    line = row.Line3D(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.ones(2, bool), 1.0)

    def pv(x):
        return PlantView(x, 0.0, True, {}, 0.01, line)

    offsets = [0.2 * i for i in range(6)]
    results = []
    for i, off in enumerate(offsets):
        plants = [pv(0.5 - off), pv(0.6 - off) if i < 5 else None]
        if i == 2:
            plants.append(pv(0.547 - off))
        results.append(PairResult(i, plants, []))
    tracks = _track_plants(results, offsets, 0.06)
    assert [round(t.x_row, 3) for t in tracks] == [0.5, 0.6]
    assert [len(t.views) for t in tracks] == [6, 5]


def _two_stems():
    """Vertical stem lines of A at x=0 and B at x=0.2 (y=0.55), and the ground z=0."""
    up = np.array([0.0, 0.0, 1.0])
    stems = [row.Line3D(np.array([x, 0.55, 0.1]), up, np.ones(1, bool), 1.0) for x in (0.0, 0.2)]
    return stems, row.GroundPlane(up, 0.0)


def _arching_blade_scene():
    """Two stems 20 cm apart (A at x=0 up to 0.45 m, B at x=0.2 up to 0.40 m) and one 4 cm wide blade of A's:
    from its collar on A at 0.40 m it rises over B's stem to its arch at x=0.25, z=0.65 and droops to its tip."""
    ys = np.arange(0.53, 0.575, 0.01)
    stem_a = np.array([(0.0, 0.55, z) for z in np.arange(0.0, 0.455, 0.01)])
    stem_b = np.array([(0.2, 0.55, z) for z in np.arange(0.0, 0.405, 0.01)])
    x = np.arange(0.01, 0.40, 0.01)
    z = 0.40 + 2.0 * x - 4.0 * x * x
    blade = np.array([(xi, y, zi) for xi, zi in zip(x, z) for y in ys])
    V = np.vstack([stem_a, stem_b, blade])
    owner = np.r_[np.zeros(len(stem_a), int), np.ones(len(stem_b), int), np.zeros(len(blade), int)]
    return V, owner, *_two_stems()


def test_a_top_blade_given_to_the_neighbour_goes_back_to_the_stem_it_comes_down_onto():
    """Shortest paths gave A's arch (over B's stem) to B: followed down from the top, one end of the blade comes
    down onto A's stem at its collar, the other hangs free; B's stem line passes under the arch, but no cloud
    goes on down it there (B is shorter), so it is not the blade's stem."""
    from analysis.row.settings import RowSettings
    from analysis.row.voxels import claim_tops

    V, owner, stems, ground = _arching_blade_scene()
    vox_top = owner.copy()
    on_blade = V[:, 0] > 0.005
    vox_top[on_blade & (V[:, 2] > 0.5)] = 1  # the arch handed to B
    claim_tops(V, ground, stems, vox_top, RowSettings())
    assert V[vox_top == 0, 2].max() == pytest.approx(0.65, abs=0.005)
    assert V[vox_top == 1, 2].max() == pytest.approx(0.40, abs=0.005)  # B keeps its own stem only
    # right from the start: nothing moves
    right = owner.copy()
    claim_tops(V, ground, stems, right, RowSettings())
    assert (right == owner).all()


def test_rejected_pieces_bring_back_a_long_chain_beside_the_plant_not_strays_or_far_ones():
    """A blade's top stretch beyond a hidden middle (a chain the outlier filter rejects whole, 5 cm from the
    plant) comes back; a clump of strays as near, and a chain 10 cm away, stay out."""
    from analysis.row.voxels import rejected_pieces

    plant = box_points((0.0, 0.0, 0.0), (0.2, 0.02, 0.3), n=21)[:, :3]
    chain = np.stack([np.full(25, 0.25), np.full(25, 0.01), 0.30 + 0.01 * np.arange(25)], -1)  # 5 cm off, 25 long
    clump = np.array([[0.1, 0.07, 0.15], [0.11, 0.07, 0.15], [0.1, 0.08, 0.16]])
    far = np.stack([np.full(25, -0.10), np.full(25, 0.01), 0.10 + 0.01 * np.arange(25)], -1)
    V = np.vstack([plant, chain, clump, far])
    keep = np.r_[np.ones(len(plant), bool), np.zeros(len(V) - len(plant), bool)]
    back = rejected_pieces(V, keep, 0.018, 20, 0.06)
    n0 = len(plant)
    assert back[n0:n0 + 25].all()
    assert not back[n0 + 25:].any() and not back[:n0].any()
    assert not rejected_pieces(V, keep, 0.018, 30, 0.06).any()  # the chain is shorter than 30 voxels


def test_a_loose_top_piece_goes_to_the_stem_its_blade_comes_down_onto_across_the_hidden_middle():
    """A's blade rises straight from its collar (x=0, z=0.40), then curves over B's stem to its arch at
    x=0.37, z=0.67; from x=0.06 to 0.16 it is hidden (behind a nearer leaf), so its top is a loose piece.
    Followed across the hidden stretch it comes down onto A's stem; only the piece is claimed."""
    from analysis.row.settings import RowSettings
    from analysis.row.voxels import claim_tops

    ys = np.arange(0.54, 0.565, 0.01)
    stem_a = np.array([(0.0, 0.55, z) for z in np.arange(0.0, 0.455, 0.01)])
    stem_b = np.array([(0.2, 0.55, z) for z in np.arange(0.0, 0.505, 0.01)])
    x = np.r_[np.arange(0.01, 0.06, 0.01), np.arange(0.17, 0.455, 0.01)]
    z = np.where(x <= 0.17, 0.40 + x, 0.57 + (x - 0.17) - 2.5 * (x - 0.17) ** 2)
    blade = np.array([(xi, y, zi) for xi, zi in zip(x, z) for y in ys])
    crossing = np.array([(0.08, y, 0.48) for y in ys])  # a bit of B's leaf where A's hidden blade runs
    V = np.vstack([stem_a, stem_b, crossing, blade])
    owner = np.r_[np.zeros(len(stem_a), int), np.ones(len(stem_b) + len(crossing), int), np.zeros(len(blade), int)]
    owner[len(V) - len(blade) + np.flatnonzero(np.repeat(x > 0.1, len(ys)))] = -1
    loose = owner < 0
    stems, ground = _two_stems()
    vox_top = owner.copy()
    claim_tops(V, ground, stems, vox_top, RowSettings(), loose=loose)
    assert V[vox_top == 0, 2].max() == pytest.approx(0.67, abs=0.005)
    assert (vox_top[~loose] == owner[~loose]).all()  # B keeps its leaf, though the way crosses it
    assert (vox_top[loose] == 0).all()
    # over the ordinary 6 cm gaps no stem is reached: the piece stays nobody's
    short = owner.copy()
    claim_tops(V, ground, stems, short, RowSettings(top_loose_gap_m=0.06), loose=loose)
    assert (short[loose] == -1).all()
