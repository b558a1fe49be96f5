"""The field scene's truth of paper 001's traits against closed forms (hil_sim/field.py)."""

import math

import numpy as np
import pytest

from hil_sim import field as fd
from hil_sim.field import FieldScene, MaizeLeaf, MaizePlant

N = fd.STEM_SEGMENTS


def polygon_area(r):
    return 0.5 * N * r * r * math.sin(2 * math.pi / N)


def stem_only(r0=0.012, rt=0.006, top=0.5):
    return MaizePlant(1, 0.3, 0.55, r0, rt, top, ())


def test_truth_of_a_bare_stem_is_its_closed_form():
    p = stem_only()
    t = FieldScene([p]).truth()["plants"][0]
    z1 = p.stem_top_z - 0.01  # the last ring; a cone closes the stem above it
    r1 = float(p.stem_radius(z1))
    a0, a1 = polygon_area(p.stem_radius_base), polygon_area(r1)
    frustum = z1 / 3 * (a0 + a1 + math.sqrt(a0 * a1))
    assert t["convex_hull_volume"] == pytest.approx(frustum + a1 * 0.01 / 3, rel=1e-9)
    # lateral area: planar isosceles trapezoids between rings, triangles in the closing cone
    zs = np.linspace(0.0, z1, 30)
    rs = p.stem_radius(zs)
    side = 2 * rs * math.sin(math.pi / N)  # polygon edge at each ring
    apothem = rs * math.cos(math.pi / N)
    slant = np.hypot(np.diff(zs), np.diff(apothem))
    lateral = N * np.sum(0.5 * (side[:-1] + side[1:]) * slant)
    lateral += N * 0.5 * side[-1] * math.hypot(0.01, apothem[-1])
    assert t["surface_area"] == pytest.approx(lateral, rel=1e-9)
    assert t["plant_width"] == pytest.approx(2 * p.stem_radius_base, rel=1e-12)  # vertices at +-90 deg
    lo, hi = fd.STEM_DIAMETER_BAND_M
    mean_d = np.mean(2 * p.stem_radius(np.linspace(lo, hi, 1001)))  # the mean diameter over the band
    assert t["stem_diameter"] == pytest.approx(mean_d, rel=1e-9)
    assert t["plant_height"] == pytest.approx(p.stem_top_z, abs=1e-12)


def test_a_leaf_adds_its_area_and_widens_the_plant_across_the_row():
    leaf = MaizeLeaf(0, 0.2, 90.0, 40.0, 0.3, 0.05)  # straight, pointing across the row (+y)
    p = MaizePlant(1, 0.3, 0.55, 0.012, 0.006, 0.5, (leaf,))
    t = FieldScene([p]).truth()["plants"][0]
    bare = FieldScene([stem_only()]).truth()["plants"][0]
    assert t["surface_area"] == pytest.approx(bare["surface_area"] + t["leaf_area"], rel=1e-12)
    # the blade reaches out by its length x sin(angle) from the collar on the stem's surface
    reach = float(p.stem_radius(0.2)) + 0.3 * math.sin(math.radians(40.0))
    assert t["plant_width"] == pytest.approx(p.stem_radius_base + reach, abs=1e-9)
    assert t["convex_hull_volume"] > bare["convex_hull_volume"]


def test_pair_truth_lists_the_front_plants_near_the_head():
    scene = FieldScene.generate(4, n_plants=8, wind_m_s=2.0)
    pt = scene.pair_truth(0.5, 2.0)
    xs = [p["position"][0] for p in pt["plants"]]
    assert xs and all(abs(x - 2.0) <= fd.PAIR_TRUTH_HALF_WIDTH_M for x in xs)
    near = [p for p in scene.plants if p.row == 0 and abs(p.x - 2.0) <= fd.PAIR_TRUTH_HALF_WIDTH_M]
    assert len(xs) == len(near)
    assert pt["travel_m"] == 2.0 and pt["time_s"] == 0.5
