"""The 19 shape traits of paper 003 against values worked out by hand, on non-convex outlines.

Both sides are checked: the measurement (analysis.leaf_shape on an outline)
and the simulator's truth (hil_sim.blade_traits on the generator's polygon).
Lengths are in units of U = 2^-6 m (exact in binary, so the box counts of the
fractal dimensions fall on exact box edges).
"""

import math

import numpy as np
import pytest

from analysis.leaf_shape import Outline, mask_traits, polygon_traits
from hil_sim.blade_traits import blade_shape_traits
from protocol.shape_traits import FEATURES

U = 2.0**-6
SQ2 = math.sqrt(2)

# L: the square [0, 2]^2 less its top right quadrant [1, 2]^2.
L_OUTER = np.array([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], float) * U


def l_shape_by_hand() -> dict:
    area = 3 * U**2
    perimeter = 8 * U  # 2 + 1 + 1 + 1 + 1 + 2
    hull_area = 4 * U**2 - 0.5 * U**2  # the square less the triangle (2,1) (2,2) (1,2)
    hull_perimeter = (6 + SQ2) * U  # 2 + 1 + sqrt 2 + 1 + 2
    # Three unit squares centred (0.5, 0.5), (1.5, 0.5), (0.5, 1.5): centroid (5/6, 5/6);
    # var x = var y = 1/12 + (1/9 + 4/9 + 1/9) / 3 = 11/36, cov = (1/9 - 2/9 - 2/9) / 3 = -1/9.
    major, minor = 11 / 36 + 4 / 36, 11 / 36 - 4 / 36  # along (1, -1) and (1, 1)
    # box along (1, -1)/sqrt2: vertices project to 0, 2/sqrt2, 1/sqrt2, 0, -1/sqrt2, -2/sqrt2 -> 4/sqrt2;
    # along (1, 1)/sqrt2: 0, 2/sqrt2, 3/sqrt2, 2/sqrt2, 3/sqrt2, 2/sqrt2 -> 3/sqrt2
    long_side, short_side = 4 / SQ2 * U, 3 / SQ2 * U
    # inscribed circle: centre (c, c) touching x = 0, y = 0 and the reflex corner (1, 1): c = sqrt2 (1 - c)
    inscribed = SQ2 / (1 + SQ2) * U
    enclosing = SQ2 * U  # (2, 0) and (0, 2) a diameter apart; (0, 0), (2, 1), (1, 2) inside
    depth = 1 / SQ2 * U  # the reflex corner (1, 1) from the hull chord x + y = 3
    effectiveness = depth / (short_side / 2)  # 2/3
    return {
        "aa": long_side / short_side, "r": area / (long_side * short_side), "ac": area / hull_area,
        "pc": perimeter / hull_perimeter, "s": 4 * math.pi * area / hull_perimeter**2,
        "e": math.sqrt(major / minor), "ff": 4 * math.pi * area / perimeter**2, "par": perimeter / area,
        # k boxes a side (k = 2 .. 32): the outline occupies 4k boxes, the filled L 3/4 k^2
        "sfd": 1.0, "ifd": 2.0,
        "c": inscribed / enclosing, "nic": 0, "apic": 0, "aaic": 0,
        "tni": 1, "eni": 1, "adi": depth, "adei": depth, "ave": effectiveness,
    }


# Notched rectangle: [0, 4] x [0, 2] less the notch [1, 2] x [1, 2] cut from the top edge, with a square hole
# [0.25, 0.75] x [1.25, 1.75] in the pillar left of the notch.
N_OUTER = np.array([(0, 0), (4, 0), (4, 2), (2, 2), (2, 1), (1, 1), (1, 2), (0, 2)], float) * U
N_HOLE = np.array([(0.25, 1.25), (0.75, 1.25), (0.75, 1.75), (0.25, 1.75)]) * U


def _box_integrals(x0, x1, y0, y1):
    """Area, first and second moments of the rectangle [x0, x1] x [y0, y1] (closed forms)."""
    w, h = x1 - x0, y1 - y0
    return np.array([w * h, (x1**2 - x0**2) / 2 * h, (y1**2 - y0**2) / 2 * w, (x1**3 - x0**3) / 3 * h,
                     (x1**2 - x0**2) / 2 * (y1**2 - y0**2) / 2, (y1**3 - y0**3) / 3 * w])


def notched_by_hand() -> dict:
    area = 8 - 1 - 0.25  # rectangle less notch less hole (units^2)
    perimeter = 12 + 2  # the rectangle's, less the notch's 1 along the top, plus its 1 + 1 + 1
    a, sx, sy, sxx, sxy, syy = _box_integrals(0, 4, 0, 2) - _box_integrals(1, 2, 1, 2) - _box_integrals(
        0.25, 0.75, 1.25, 1.75)
    assert a == area
    cx, cy = sx / a, sy / a
    vxx, vxy, vyy = sxx / a - cx * cx, sxy / a - cx * cy, syy / a - cy * cy
    mid, rad = (vxx + vyy) / 2, math.hypot((vxx - vyy) / 2, vxy)
    theta = 0.5 * math.atan2(2 * vxy, vxx - vyy)  # the major axis' direction
    v = N_OUTER / U
    along = v[:, 0] * math.cos(theta) + v[:, 1] * math.sin(theta)
    across = -v[:, 0] * math.sin(theta) + v[:, 1] * math.cos(theta)
    sides = sorted([along.max() - along.min(), across.max() - across.min()])
    short_side, long_side = sides
    depth = 1.0  # the notch's floor (2, 1) - (1, 1) from the hull chord y = 2
    return {
        "aa": long_side / short_side, "r": area / (long_side * short_side), "ac": area / 8, "pc": perimeter / 12,
        "s": 4 * math.pi * area / 12**2, "e": math.sqrt((mid + rad) / (mid - rad)),
        "ff": 4 * math.pi * area / perimeter**2, "par": perimeter / (area * U),
        # inscribed: radius 1 centred (3, 1) in the 2 x 2 right part; enclosing: the rectangle's half diagonal
        "c": 1 / math.sqrt(4 + 1), "nic": 1, "apic": 4 * 0.5 * U, "aaic": 0.25 * U**2,
        "tni": 1, "eni": 1, "adi": depth * U, "adei": depth * U, "ave": depth / (short_side / 2),
    }


# the measurement's inscribed circle: found on a raster of the outline, refined against the outline itself
RASTER = {"c": 1e-3}
EXACT = 1e-9


def check(got: dict, hand: dict, tolerance: dict) -> None:
    for k, want in hand.items():
        tol = tolerance.get(k, EXACT)
        assert got[k] == pytest.approx(want, rel=tol, abs=1e-12), k


def test_hand_values_cover_every_trait():
    assert set(l_shape_by_hand()) == set(FEATURES)
    assert set(notched_by_hand()) | {"sfd", "ifd"} == set(FEATURES)


@pytest.mark.parametrize("side", ["measurement", "truth"])
def test_l_shape(side):
    got = polygon_traits(Outline(L_OUTER)) if side == "measurement" else blade_shape_traits(L_OUTER)
    check(got, l_shape_by_hand(), {**RASTER, "sfd": 1e-6, "ifd": 1e-6} if side == "measurement"
          else {"c": 1e-4, "sfd": 1e-6, "ifd": 1e-6})


@pytest.mark.parametrize("side", ["measurement", "truth"])
def test_notched_rectangle_with_a_hole(side):
    got = (polygon_traits(Outline(N_OUTER, [N_HOLE])) if side == "measurement"
           else blade_shape_traits(N_OUTER, [N_HOLE]))
    check(got, notched_by_hand(), RASTER if side == "measurement" else {"c": 1e-4})


@pytest.mark.parametrize("side", ["measurement", "truth"])
def test_traits_do_not_depend_on_the_outline_turning(side):
    """Turned 30 deg about an arbitrary point, drawn clockwise: every trait but the box counts stands."""
    a = math.radians(30)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    outer = (N_OUTER @ R.T + [0.013, -0.004])[::-1]
    hole = N_HOLE @ R.T + [0.013, -0.004]
    got = polygon_traits(Outline(outer, [hole])) if side == "measurement" else blade_shape_traits(outer, [hole])
    check(got, notched_by_hand(), RASTER if side == "measurement" else {"c": 1e-4})


def test_mask_path_measures_the_l_shape():
    """The L rasterised at 0.1 mm (156 px a side) through the mask path: within a few pixels' worth."""
    px = 1e-4
    mask, _ = Outline(L_OUTER).rasterise(px)
    got = mask_traits(mask, px)
    hand = l_shape_by_hand()
    for k in ("aa", "r", "ac", "e", "ff", "c", "ave"):
        assert got[k] == pytest.approx(hand[k], rel=0.03), k
    assert got["par"] == pytest.approx(hand["par"], rel=0.03)
    assert (got["tni"], got["eni"], got["nic"]) == (1, 1, 0)
