"""Paper 003's seedling scene: leaf outlines, meshes, placement, truth and the top-view rig."""

import math

import numpy as np
import pytest

from analysis.leaf_shape import CLASSES, Outline, polygon_traits
from hil_sim import seedlings as sd
from protocol import labels as L


def _area2d(v):
    a, b = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()


@pytest.mark.parametrize("cls", CLASSES)
def test_blade_mesh_covers_the_outline(cls):
    rng = np.random.default_rng(4)
    for _ in range(3):
        b = sd.blade_outline(rng, cls, 0.06)
        flat, faces = sd.flat_blade_mesh(b["outer"], b["holes"])
        v = flat[faces]
        mesh_area = _area2d(v)
        assert mesh_area == pytest.approx(Outline(b["outer"], b["holes"]).area, rel=3e-3)
        assert b["outer"][:, 0].min() == pytest.approx(0.0) and b["outer"][:, 0].max() == pytest.approx(0.06)


def test_classes_differ_as_the_paper_describes():
    """Mosaic leaves are deeply indented, round ones nearly entire and round (paper 003, Fig. 4)."""
    rng = np.random.default_rng(0)
    eni, aa, ac = {}, {}, {}
    for cls in CLASSES:
        t = [polygon_traits(Outline(b["outer"], b["holes"]))
             for b in (sd.blade_outline(rng, cls, 0.06) for _ in range(12))]
        eni[cls] = np.mean([x["eni"] for x in t])
        aa[cls] = np.mean([x["aa"] for x in t])
        ac[cls] = np.mean([x["ac"] for x in t])
    assert eni["mosaic"] > eni["semi_mosaic"] > eni["round"]
    assert ac["mosaic"] < ac["semi_mosaic"] < ac["round"]
    assert aa["round"] < aa["mosaic"]
    assert eni["round"] < 0.5 and eni["mosaic"] >= 2


def test_generate_is_deterministic_and_fits():
    a, b = sd.SeedlingScene.generate(3), sd.SeedlingScene.generate(3)
    ta, tb = a.truth(), b.truth()
    assert ta["leaf_area"] == tb["leaf_area"] and ta["plant_height"] == tb["plant_height"]
    assert 3 <= ta["leaf_count"] <= 6 and ta["shape_class"] in CLASSES
    for k, leaf in enumerate(a.leaves):  # every leaf clears the rim, the soil and the leaves before it
        assert sd._problem(sd._leaf_points(leaf, petiole=True), a.leaves[:k]) is None
    with pytest.raises(ValueError):
        sd.SeedlingScene.generate(0, shape_class="oval")


def test_truth_is_from_the_meshes():
    sc = sd.SeedlingScene.generate(5, n_leaves=4, shape_class="round")
    t = sc.truth()
    blades = [s for s in sc.surfaces if L.is_leaf(s.label)]
    assert t["leaf_count"] == len(blades) == 4
    assert t["leaf_area"] == pytest.approx(sum(s.triangle_areas_normals()[0].sum() for s in blades))
    plant = np.concatenate([s.vertices for s in sc.surfaces if L.is_plant(s.label)])
    assert t["plant_height"] == pytest.approx(plant[:, 2].max() - sd.RIM_Z)
    for leaf in t["leaves"]:  # bending is isometric; cupping stretches a little
        assert leaf["leaf_area"] == pytest.approx(leaf["flat_area"], rel=0.02)
        assert leaf["shape_class"] == "round" and set(leaf["shape"]) >= {"aa", "ff", "eni"}


def test_flat_leaf_keeps_its_area():
    """With no bend, roll or cup the placed blade is the flat outline moved rigidly."""
    rng = np.random.default_rng(1)
    b = sd.blade_outline(rng, "mosaic", 0.07)
    flat, faces = sd.flat_blade_mesh(b["outer"], b["holes"])
    pts = sd.place(flat, 0.03, [0, 0, 0.18], 0.7, math.radians(35), 0.0, 0.0, 0.0, 0.02)
    v = pts[faces]
    area3d = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()
    v2 = flat[faces]
    area2d = _area2d(v2)
    assert area3d == pytest.approx(area2d, rel=1e-9)
    # the blade base sits petiole-length along the inclined midrib
    base = sd.place(np.array([[0.0, 0.0]]), 0.03, [0, 0, 0.18], 0.7, math.radians(35), 0.0, 0.0, 0.0, 0.02)[0]
    assert np.linalg.norm(base - [0, 0, 0.18]) == pytest.approx(0.03)
    assert base[2] - 0.18 == pytest.approx(0.03 * math.sin(math.radians(35)))


def test_rig_is_paper_003s():
    rig = sd.seedling_rig()
    assert rig.image_size == (2452, 2056)
    assert np.linalg.norm(rig.T) == pytest.approx(sd.BASELINE_M)
    # two points 1 mm apart on the rim plane below the midpoint: 1 / 0.2188 pixels apart
    uv, z = rig.project([[0.0, 0.0, sd.RIM_Z], [0.001, 0.0, sd.RIM_Z]], 0)
    assert np.linalg.norm(uv[1] - uv[0]) == pytest.approx(1 / 0.2188, rel=0.01)
    assert z[0] == pytest.approx(sd.CAMERA_Z - sd.RIM_Z)
    # looking straight down: the left camera's optical axis is world -z
    assert rig.world_from_camera(0)[:3, 2] == pytest.approx([0, 0, -1])
    # the whole pot is in both views
    t = np.linspace(0, 2 * np.pi, 64)
    rim = np.column_stack([sd.POT_TOP_RADIUS * np.cos(t), sd.POT_TOP_RADIUS * np.sin(t), np.full(64, sd.RIM_Z)])
    for cam in (0, 1):
        uv, _ = rig.project(rim, cam)
        assert (uv > 0).all() and (uv[:, 0] < 2452).all() and (uv[:, 1] < 2056).all()


def test_render_small():
    from analysis.segment import plant_mask
    from hil_sim.render import StereoRenderer

    sc = sd.SeedlingScene.generate(2, n_leaves=3)
    out = StereoRenderer(sc, sd.seedling_rig(640, 512)).render(0.0, 7e-5)
    labels = out.left.labels
    assert {L.POT, L.SOIL, L.STEM, L.leaf(0), L.leaf(1), L.leaf(2)} <= set(np.unique(labels).tolist())
    leaf = L.is_leaf(labels)
    assert 60 < out.left.image[leaf][:, 1].mean() < 220  # lit, not saturated
    assert np.mean(plant_mask(out.left.image)[leaf]) > 0.95
    assert np.mean(plant_mask(out.left.image)[labels == L.SOIL]) < 0.01
    # the depth of the rim is the camera height above it
    assert np.median(out.left.depth[labels == L.SOIL]) == pytest.approx(sd.CAMERA_Z - sd.SOIL_Z, abs=0.01)


def test_config_builds_the_scene():
    from device.rig.config import load
    from hil_sim.scenes import build

    cfg = load("device/configs/sim-seedling.toml")
    assert cfg["sim"]["scene"] == "seedling" and (cfg["sim"]["width"], cfg["sim"]["height"]) == (2452, 2056)
    setup = build({**cfg["sim"], "width": 320, "height": 256, "leaf_shape": "mosaic"})
    assert isinstance(setup.scene, sd.SeedlingScene) and not setup.travels
    assert setup.scene.params["shape_class"] == "mosaic"
    assert setup.optics.image_size == (320, 256)
