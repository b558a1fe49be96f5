"""Scene truth against exact geometry, and the generated plants' guarantees."""

import json
import math

import numpy as np
import pytest
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from hil_sim import scene as sc
from hil_sim.optics import SimStereoRig, rot_z
from protocol import labels as L

TEX = np.full((4, 4, 3), 0.5, np.float32)
SEEDS = (0, 1, 2, 3, 4)


def rect(base, azimuth_deg, length, width, tilt_deg, label):
    return sc.leaf_surface(f"r{label}", base, math.radians(azimuth_deg), length, width, math.radians(tilt_deg),
                           label=label, texture=TEX, outline="rectangle", grid=(6, 4))


@pytest.fixture(scope="module")
def plants():
    return {s: sc.PlantScene.generate(s) for s in SEEDS}


def test_flat_rectangular_leaves_have_exact_truth():
    a = rect([0, 0, 0.10], 0, 0.12, 0.05, 30, L.leaf(0))
    b = rect([0, 0, 0.20], 120, 0.10, 0.04, 60, L.leaf(1))
    t = sc.Scene([a, b]).truth()
    assert t["leaf_count"] == 2
    la, lb = t["leaves"]
    assert la["area"] == pytest.approx(0.12 * 0.05, rel=1e-12)
    assert lb["area"] == pytest.approx(0.10 * 0.04, rel=1e-12)
    assert t["leaf_area"] == pytest.approx(0.12 * 0.05 + 0.10 * 0.04, rel=1e-12)
    assert la["tilt"] == pytest.approx(30, abs=1e-9) and lb["tilt"] == pytest.approx(60, abs=1e-9)
    assert t["mean_tilt_angle"] == pytest.approx((30 * 0.006 + 60 * 0.004) / 0.010, abs=1e-9)
    assert (la["length"], la["width"]) == pytest.approx((0.12, 0.05), rel=1e-12)
    assert (lb["length"], lb["width"]) == pytest.approx((0.10, 0.04), rel=1e-12)
    # No stem: the lowest plant point (leaf a's base) is the base.
    assert la["attach_height"] == pytest.approx(0.0, abs=1e-12)
    assert lb["attach_height"] == pytest.approx(0.10, abs=1e-12)
    assert t["plant_height"] == pytest.approx(0.20 + 0.10 * math.sin(math.radians(60)) - 0.10, abs=1e-12)
    json.dumps(t)


def test_convex_hull_of_two_parallel_rectangles_is_the_box():
    a = rect([0, 0, 0.10], 30, 0.12, 0.05, 0, L.leaf(0))
    b = rect([0, 0, 0.17], 30, 0.12, 0.05, 0, L.leaf(1))
    t = sc.Scene([a, b]).truth()
    assert t["convex_hull_volume"] == pytest.approx(0.12 * 0.05 * 0.07, rel=1e-9)
    assert t["mean_tilt_angle"] == pytest.approx(0.0, abs=1e-9)
    assert sc.Scene([a]).truth()["convex_hull_volume"] == 0.0  # flat: no volume


def test_stem_base_defines_plant_height():
    stem = sc.Surface("stem", *sc.revolve([[0.004, 0.11], [0.004, 0.30]], 12), L.STEM, TEX)
    leaf = rect([0.004, 0, 0.25], 0, 0.10, 0.04, 45, L.leaf(0))
    t = sc.Scene([stem, leaf]).truth()
    assert t["plant_height"] == pytest.approx(0.25 + 0.10 * math.sin(math.radians(45)) - 0.11, abs=1e-12)
    assert t["leaves"][0]["attach_height"] == pytest.approx(0.14, abs=1e-12)


def test_bent_leaf_keeps_its_midrib_length_and_base_angle():
    leaf = sc.leaf_surface("l", [0, 0, 0], 0.3, 0.15, 0.05, math.radians(40), math.radians(30), 0.12,
                           label=L.leaf(0), texture=TEX)
    rows, cols = leaf.grid
    mid = leaf.vertices.reshape(rows, cols, 3)[:, cols // 2]
    seg = np.diff(mid, axis=0)
    # chords of a circular arc: total = arc * sinc(half the bend per segment)
    half = math.radians(30) / (rows - 1) / 2
    assert np.linalg.norm(seg, axis=1).sum() == pytest.approx(0.15 * math.sin(half) / half, rel=1e-12)
    first = math.degrees(math.atan2(seg[0, 2], np.hypot(seg[0, 0], seg[0, 1])))
    assert first == pytest.approx(40 - math.degrees(half), abs=1e-9)
    # the cup lifts both margins equally: the chord width is the outline width
    assert sc.Scene([leaf]).truth()["leaves"][0]["width"] == pytest.approx(0.05, rel=2e-3)


def test_given_inclination_sets_the_tilt_of_flat_leaves():
    p = sc.PlantScene.generate(11, leaf_inclination_deg=35.0, leaf_bend_deg=0.0, leaf_cup=0.0)
    tilts = [lf["tilt"] for lf in p.truth()["leaves"]]
    assert tilts == pytest.approx([35.0] * 8, abs=1e-9)


def test_plants_are_sane(plants):
    for seed, p in plants.items():
        t = p.truth()
        json.dumps(t)
        assert t["leaf_count"] == 8 >= 6
        assert 0.2 < t["plant_height"] < MAX_HEIGHT
        assert 5 < t["mean_tilt_angle"] < 55
        assert 8 * 0.10 * 0.04 * 0.5 < t["leaf_area"] < 8 * 0.18 * 0.07 * 0.8
        assert 0 < t["convex_hull_volume"] < math.pi * 0.2**2 * 0.35
        heights = [lf["attach_height"] for lf in t["leaves"]]
        assert np.all(np.diff(heights) >= sc.MIN_LEAF_GAP - 1e-12)
        for lf in t["leaves"]:
            assert 0.099 < lf["length"] <= 0.18 and 0.035 < lf["width"] <= 0.07
            assert 0 < lf["tilt"] < 60
        plant = np.concatenate([s.vertices for s in p.surfaces if L.is_plant(s.label)])
        assert np.hypot(plant[:, 0], plant[:, 1]).max() <= 0.2
        assert plant[:, 2].max() <= 0.45


MAX_HEIGHT = sc.MAX_PLANT_TOP_Z - sc.SOIL_Z


def _segments_hit(mesh_surfaces, segments) -> bool:
    """Does any segment (p, q) cross a triangle of the meshes? (exact, by Embree ray casts)"""
    es = rtcs.EmbreeScene()
    v = np.concatenate([s.vertices for s in mesh_surfaces])
    off = np.cumsum([0] + [len(s.vertices) for s in mesh_surfaces])
    f = np.concatenate([s.faces + o for s, o in zip(mesh_surfaces, off)])
    TriangleMesh(es, v.astype(np.float32), f.astype(np.int32))
    p, q = segments
    tfar = es.run(p.astype(np.float32), (q - p).astype(np.float32), query="DISTANCE")
    return bool(np.any(tfar <= 1.0))


def _edges(s: sc.Surface):
    tri = s.vertices[s.faces]
    p, q = tri.reshape(-1, 3), np.roll(tri, -1, axis=1).reshape(-1, 3)
    keep = np.linalg.norm(q - p, axis=1) > 0  # the collapsed leaf tip has zero-length edges
    return p[keep], q[keep]


def test_leaves_do_not_intersect_each_other_or_the_pot(plants):
    # the check itself: two crossing rectangles are caught, two parallel ones are not
    a, b = rect([0, 0, 0], 0, 0.1, 0.04, 0, 10), rect([0.05, -0.05, -0.01], 90, 0.1, 0.04, 10, 11)
    c = rect([0, 0, 0.01], 0, 0.1, 0.04, 0, 12)
    assert _segments_hit([b], _edges(a)) or _segments_hit([a], _edges(b))
    assert not _segments_hit([c], _edges(a)) and not _segments_hit([a], _edges(c))
    for seed, p in plants.items():
        leaves = [s for s in p.surfaces if L.is_leaf(s.label)]
        pot = [s for s in p.surfaces if s.label == L.POT]
        for i, a in enumerate(leaves):
            others = [b for b in leaves if b is not a]
            assert not _segments_hit(others + pot, _edges(a)), f"seed {seed}: {a.name} crosses another mesh"
            for b in leaves[i + 1:]:
                d = np.linalg.norm(a.vertices[:, None] - b.vertices[None, ::7], axis=2).min()
                assert d > 0.005, f"seed {seed}: {a.name} and {b.name} only {d * 1000:.1f} mm apart"
        for s in pot:  # and no pot edge pierces a leaf
            assert not _segments_hit(leaves, _edges(s))


def test_plant_pot_and_turntable_are_inside_both_images(plants):
    rig = SimStereoRig.default()
    w, h = rig.image_size
    for p in list(plants.values())[:3]:
        pts = np.concatenate([s.vertices for s in p.surfaces if s.label in (L.POT, L.STEM) or L.is_leaf(s.label)])
        for angle in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            for cam in (0, 1):
                uv, z = rig.project(pts @ rot_z(angle).T, cam)
                assert np.all(z > 0.3)
                assert uv.min() >= 10 and uv[:, 0].max() <= w - 11 and uv[:, 1].max() <= h - 11
    # the whole working volume, z 0..0.45 m within 0.2 m of the axis, and the turntable rim
    th = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    ring = lambda r, z: np.stack([r * np.cos(th), r * np.sin(th), np.full_like(th, z)], -1)
    vol = np.concatenate([ring(0.2, 0.0), ring(0.2, 0.45), ring(sc.TURNTABLE_RADIUS, -sc.TURNTABLE_THICKNESS)])
    for cam in (0, 1):
        uv, _ = rig.project(vol, cam)
        assert uv.min() >= 0 and uv[:, 0].max() <= w - 1 and uv[:, 1].max() <= h - 1


def test_generation_is_deterministic_and_params_rebuild_the_plant(plants):
    a = plants[2]
    b = sc.PlantScene.generate(2)
    c = sc.PlantScene.generate(**a.truth()["params"])
    for sa, sb, scc in zip(a.surfaces, b.surfaces, c.surfaces):
        assert np.array_equal(sa.vertices, sb.vertices) and np.array_equal(sa.texture, sb.texture)
        assert np.allclose(sa.vertices, scc.vertices, atol=1e-12, rtol=0)
    assert not np.array_equal(plants[0].surfaces[-1].vertices, plants[1].surfaces[-1].vertices)


def test_bad_parameters_are_refused():
    with pytest.raises(TypeError):
        sc.PlantScene.generate(0, leaf_colour=3)
    with pytest.raises(ValueError):
        sc.PlantScene.generate(0, n_leaves=14)  # cannot keep 2.5 cm between attachments
    with pytest.raises(ValueError):
        sc.PlantScene.generate(0, leaf_length=[0.1, 0.12])  # not one per leaf
