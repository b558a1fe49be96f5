"""The field scene (a maize row passing a side-view head) against exact answers: truth, wind, parallax, labels."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from hil_sim import field as fd
from hil_sim.field import FieldScene, MaizeLeaf, MaizePlant, PlantSurface
from hil_sim.optics import SimStereoRig
from hil_sim.render import StereoRenderer
from protocol import labels as L

EXPOSURE = 3e-4
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)


@pytest.fixture(scope="module")
def rig():
    return SimStereoRig.field_side_view(320, 256)


@pytest.fixture(scope="module")
def still_row():
    return FieldScene.generate(3, n_plants=8)


@pytest.fixture(scope="module")
def still_renderer(still_row, rig):
    return StereoRenderer(still_row, rig)


def one_leaf_plant(leaf_angle_deg=35.0, node_height=0.2, bend_deg=0.0, length=0.4, azimuth_deg=0.0):
    leaf = MaizeLeaf(0, node_height, azimuth_deg, leaf_angle_deg, length, 0.06, bend_deg)
    return MaizePlant(1, 0.3, 0.55, 0.011, 0.006, 0.35, (leaf,))


def leaf_surfaces(scene_or_surfaces):
    surfaces = getattr(scene_or_surfaces, "surfaces", scene_or_surfaces)
    return [s for s in surfaces if isinstance(s, PlantSurface) and L.is_leaf(s.label)]


def test_truth_of_a_constructed_straight_leaf_is_exact():
    plant = one_leaf_plant()
    scene = FieldScene([plant])
    leaf_t = scene.truth()["plants"][0]["leaves"][0]
    assert leaf_t["leaf_angle_deg"] == pytest.approx(35.0, abs=1e-12)
    assert leaf_t["node_height"] == pytest.approx(0.2, abs=1e-15)
    c, m, s = (np.array(leaf_t[k]) for k in ("collar", "midrib", "stem"))
    assert fd.triplet_angle_deg(c, m, s) == pytest.approx(35.0, abs=1e-9)
    assert math.hypot(c[0] - 0.3, c[1] - 0.55) == pytest.approx(float(plant.stem_radius(0.2)), abs=1e-12)
    # M is the mesh's midrib point at the end of the straight part; S is straight below C
    (surface,) = leaf_surfaces(scene)
    rows, cols = surface.grid
    midrib = surface.vertices.reshape(rows, cols, 3)[:, cols // 2]
    np.testing.assert_allclose(midrib[fd.MIDRIB_POINT_ROW], m, atol=1e-15)
    np.testing.assert_allclose((s - c)[:2], 0.0, atol=1e-15)
    # a flat straight strap: area = length x the outline's trapezoid integral, close to the continuous one
    u = np.linspace(0, 1, rows)
    width = 0.06 * fd.maize_outline(u)
    trapezoids = 0.4 * float(np.sum(0.5 * (width[1:] + width[:-1]) * np.diff(u)))
    assert leaf_t["area"] == pytest.approx(trapezoids, rel=1e-9)
    fine = np.linspace(0, 1, 200001)
    assert leaf_t["area"] == pytest.approx(0.4 * 0.06 * np.trapezoid(fd.maize_outline(fine), fine), rel=0.01)
    plant_t = scene.truth()["plants"][0]
    assert plant_t["plant_height"] == pytest.approx(0.2 + 0.4 * math.cos(math.radians(35.0)), abs=1e-12)
    assert plant_t["leaf_count"] == 1 and plant_t["position"] == [0.3, 0.55]


def test_an_arching_leaf_keeps_its_collar_angle_and_droops_beyond_it():
    scene = FieldScene([one_leaf_plant(leaf_angle_deg=40.0, bend_deg=90.0)])
    leaf_t = scene.truth()["plants"][0]["leaves"][0]
    assert fd.triplet_angle_deg(leaf_t["collar"], leaf_t["midrib"], leaf_t["stem"]) == pytest.approx(40.0, abs=1e-9)
    (surface,) = leaf_surfaces(scene)
    rows, cols = surface.grid
    midrib = surface.vertices.reshape(rows, cols, 3)[:, cols // 2]
    tip_dir = midrib[-1] - midrib[-2]
    assert math.degrees(math.atan2(tip_dir[2], math.hypot(*tip_dir[:2]))) == pytest.approx(50.0 - 90.0, abs=1.5)
    length = np.linalg.norm(np.diff(midrib, axis=0), axis=1).sum()
    assert length == pytest.approx(0.4, rel=2e-3)  # chords of an arc: a little shorter


def test_wind_is_deterministic_in_seed_and_time():
    a, b = FieldScene.generate(5, n_plants=3, wind_m_s=2.0), FieldScene.generate(5, n_plants=3, wind_m_s=2.0)
    va = [s.vertices for s in leaf_surfaces(a.at_time(0.7))]
    for x, y in zip(va, [s.vertices for s in leaf_surfaces(b.at_time(0.7))]):
        np.testing.assert_array_equal(x, y)
    later = [s.vertices for s in leaf_surfaces(a.at_time(0.9))]
    moved = [np.abs(x - y).max() for x, y in zip(va, later)]
    assert min(moved) > 1e-4 and max(moved) < 0.1  # every leaf sways, none jumps
    calm = FieldScene.generate(5, n_plants=3)
    for x, y, z in zip(leaf_surfaces(calm.at_time(0.0)), leaf_surfaces(calm.at_time(1.3)), leaf_surfaces(calm)):
        np.testing.assert_array_equal(x.vertices, y.vertices)
        np.testing.assert_array_equal(x.vertices, z.vertices)
    # the scene's topology is unchanged, so the renderer can take the swayed surfaces
    assert [len(s.vertices) for s in a.at_time(0.9)] == [len(s.vertices) for s in a.surfaces]


def test_truth_under_wind_is_the_instantaneous_shape():
    scene = FieldScene.generate(5, n_plants=2, wind_m_s=3.0)
    rest = {(p["plant_id"], lf["label"]): lf for p in FieldScene.generate(5, n_plants=2).truth()["plants"]
            for lf in p["leaves"]}
    t = 0.45
    truth = scene.truth(t)
    surfaces = {(s.plant_id, s.label): s for s in leaf_surfaces(scene.at_time(t))}
    deviations = []
    for p in truth["plants"]:
        for lf in p["leaves"]:
            s = surfaces[(p["plant_id"], lf["label"])]
            rows, cols = s.grid
            np.testing.assert_allclose(s.vertices.reshape(rows, cols, 3)[fd.MIDRIB_POINT_ROW, cols // 2], lf["midrib"],
                                       atol=1e-12)
            assert fd.triplet_angle_deg(lf["collar"], lf["midrib"], lf["stem"]) == pytest.approx(lf["leaf_angle_deg"],
                                                                                              abs=1e-9)
            r = rest[(p["plant_id"], lf["label"])]
            assert lf["node_height"] == pytest.approx(r["node_height"], abs=1e-15)  # collars do not move
            deviations.append(abs(lf["leaf_angle_deg"] - r["leaf_angle_deg"]))
    assert 0.5 < max(deviations) <= 3.0 * fd.WIND_ANGLE_DEG_PER_M_S + 1e-9


def test_labels_are_distinct_per_plant_and_leaf(still_row):
    keys = [(s.plant_id, s.label) for s in still_row.surfaces if isinstance(s, PlantSurface)]
    assert len(keys) == len(set(keys))
    assert {pid for pid, _ in keys} == set(range(1, 17))  # 8 front, 8 background
    for p in still_row.truth()["plants"]:
        labels = [lf["label"] for lf in p["leaves"]]
        assert labels == [L.leaf(i) for i in range(len(labels))] and 7 <= len(labels) <= 10
        assert 0.5 < p["plant_height"] <= fd.MAX_PLANT_TOP_Z_M
        heights = [lf["node_height"] for lf in p["leaves"]]
        assert np.all(np.diff(heights) >= fd.MIN_NODE_GAP_M * 0.99)
    assert {s.label for s in still_row.surfaces if not isinstance(s, PlantSurface)} == {L.SOIL, L.BACKGROUND}


def test_field_rig_looks_sideways_from_the_vehicle(rig):
    R = rig.world_from_left[:3, :3]
    np.testing.assert_allclose(R[:, 0], [1.0, 0.0, 0.0], atol=1e-12)  # image x = direction of travel
    assert R[1, 2] > 0.99 and R[2, 2] < 0  # looking at the row, slightly down
    np.testing.assert_allclose(rig.centre(0), [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(rig.centre(1) - rig.centre(0), [0.089, 0.0, 0.0], atol=1e-12)  # baseline along x
    h = rig.image_size[1]
    (foot, top), _ = rig.project([[0.0, 0.55, 0.0], [0.0, 0.55, 0.95]], 0)
    assert 0.8 * h < foot[1] < h - 1 and 0 < top[1] < 0.1 * h  # the row from the soil to 0.95 m
    moved = rig.moved((0.2, 0.0, 0.0))
    (p0,), _ = rig.project([[0.3, 0.55, 0.5]], 0)
    (p1,), _ = moved.project([[0.5, 0.55, 0.5]], 0)
    np.testing.assert_allclose(p0, p1, atol=1e-9)  # moving the rig = moving the world the other way
    assert moved._rays is rig._rays


def test_moving_the_rig_shifts_the_image_by_the_motion_parallax(still_row, still_renderer, rig):
    """A stem at depth Z moves by fx * 0.2 / Z pixels to the left when the vehicle drives 0.2 m on."""
    fx = rig.K[0][0, 0]
    plant = next(p for p in still_row.plants if p.row == 0 and p.x > 0.5)
    views = [still_renderer.render(0.0, EXPOSURE, rig_offset_m=(plant.x - 0.1 + d, 0.0, 0.0)).left for d in (0.0, 0.2)]
    columns = []
    for v in views:
        stem = (v.labels == L.STEM) & (v.plant_ids == plant.plant_id)
        columns.append({r: np.flatnonzero(stem[r]) for r in range(stem.shape[0]) if stem[r].sum() >= 3})
    rows = [r for r in columns[0] if r in columns[1]]
    assert len(rows) > 20

    def pinhole_x(cols, r):  # the stem's centre in this row, undistorted (the parallax is a pinhole's)
        pix = np.array([[[cols.mean(), r]]], np.float64)
        return cv2.undistortPoints(pix, rig.K[0], rig.D[0], criteria=CRIT)[0, 0, 0] * fx

    shift = np.array([pinhole_x(columns[0][r], r) - pinhole_x(columns[1][r], r) for r in rows])
    # the silhouette's centre is the axis, which lies a stem radius behind the visible surface
    first = rig.moved((plant.x - 0.1, 0.0, 0.0))
    pose = first.world_from_left
    depth = []
    for r in rows:
        surface = rig.rays(0).reshape(*views[0].depth.shape, 3)[r, columns[0][r]] * views[0].depth[r, columns[0][r], None]
        z_world = (surface @ pose[:3, :3].T + pose[:3, 3])[:, 2].mean()
        depth.append(first.project([[plant.x, plant.y, z_world]], 0)[1][0])
    expected = fx * 0.2 / np.array(depth)
    assert np.median(expected) == pytest.approx(fx * 0.2 / (plant.y - 0.01), rel=0.1)
    error = np.abs(shift - expected)  # pixel-quantised stem edges, a leaf hiding part of it in a few rows
    assert np.median(error) < 0.4 and np.quantile(error, 0.9) < 1.0


def test_labelled_pixels_back_project_onto_their_plant(rig):
    scene = FieldScene.generate(11, n_plants=5, wind_m_s=2.5)
    t, x = 0.37, 0.45
    surfaces = scene.at_time(t)
    out = StereoRenderer(scene, rig).render(0.0, EXPOSURE, rig_offset_m=(x, 0.0, 0.0), surfaces=surfaces)
    moved = rig.moved((x, 0.0, 0.0))
    by_key = {(s.plant_id, s.label): s for s in surfaces if isinstance(s, PlantSurface)}
    plants = {p.plant_id: p for p in scene.plants}
    for cam, view in ((0, out.left), (1, out.right)):
        pose = moved.world_from_camera(cam)
        assert np.isfinite(view.depth).all()  # soil and sky close the scene
        pts = (rig.rays(cam) * view.depth.reshape(-1, 1)) @ pose[:3, :3].T + pose[:3, 3]
        labels, ids = view.labels.ravel(), view.plant_ids.ravel()
        soil = labels == L.SOIL
        assert soil.sum() > 1000 and np.abs(pts[soil, 2]).max() < 1e-5
        assert np.all(ids[L.is_plant(labels)] > 0) and np.all(ids[~L.is_plant(labels)] == 0)
        seen = set(zip(ids[ids > 0].tolist(), labels[ids > 0].tolist()))
        assert len(seen) > 30
        for pid, lab in seen:
            sel = (ids == pid) & (labels == lab)
            p = pts[sel]
            if lab == L.STEM:  # on the stem's (24-gon) surface, or its closing cone
                plant = plants[pid]
                radial = np.hypot(p[:, 0] - plant.x, p[:, 1] - plant.y)
                cone = p[:, 2] > plant.stem_top_z - 0.01
                expected = np.where(cone, plant.stem_radius_top * (plant.stem_top_z - p[:, 2]) / 0.01,
                                    plant.stem_radius(np.clip(p[:, 2], 0, None)))
                np.testing.assert_allclose(radial, expected, atol=3e-4)
            else:  # within one mesh edge of that leaf's vertices
                s = by_key[(pid, lab)]
                d, _ = cKDTree(s.vertices).query(p)
                assert d.max() < s.max_edge()


def test_the_swayed_scene_is_rendered_not_a_cached_one(rig):
    scene = FieldScene.generate(2, n_plants=3, wind_m_s=4.0)
    r = StereoRenderer(scene, rig)
    a = r.render(0.0, EXPOSURE, rig_offset_m=(0.2, 0, 0), surfaces=scene.at_time(0.0)).left
    b = r.render(0.0, EXPOSURE, rig_offset_m=(0.2, 0, 0), surfaces=scene.at_time(0.3)).left
    c = r.render(0.0, EXPOSURE, rig_offset_m=(0.2, 0, 0), surfaces=scene.at_time(0.0)).left
    assert (a.labels != b.labels).sum() > 50
    np.testing.assert_array_equal(a.labels, c.labels)
    np.testing.assert_array_equal(a.depth, c.depth)
    with pytest.raises(ValueError, match="vertex counts"):
        r.render(0.0, EXPOSURE, surfaces=scene.at_time(0.0)[:-1])


def test_every_plant_of_the_row_is_seen_whole_somewhere_along_the_pass(still_row, still_renderer, rig):
    w, h = rig.image_size
    x0, x1 = still_row.front_row_x_m
    offsets = np.arange(x0 - 0.2, x1 + 0.2 + 1e-9, 0.2)  # a trigger every 0.2 m, as paper 002
    truth = {p["plant_id"]: p for p in still_row.truth()["plants"]}
    for p in (p for p in still_row.plants if p.row == 0):
        top = truth[p.plant_id]["plant_height"]
        whole = []
        for s in offsets:
            uv, z = rig.moved((s, 0, 0)).project([[p.x, p.y, 0.0], [p.x, p.y, top]], 0)
            whole.append(bool(np.all((uv >= 0) & (uv <= [w - 1, h - 1])) and np.all(z > 0)))
        assert any(whole), f"plant {p.plant_id} is never in view from its base to its top"
    seen = set()
    for s in offsets[::2]:
        seen |= set(np.unique(still_renderer.render(0.0, EXPOSURE, rig_offset_m=(s, 0, 0)).left.plant_ids).tolist())
    assert {p.plant_id for p in still_row.plants if p.row == 0} <= seen
