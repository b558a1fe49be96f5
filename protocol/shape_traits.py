"""Paper 003's 19 leaf shape traits: their definitions, shared by the measurement and the simulator's truth.

The measurement (analysis.leaf_shape, from the outline a mask gives) and the
simulator's truth (hil_sim.blade_traits, from the generator's exact blade) each
work out the quantities of ``ShapeQuantities`` their own way, and both turn
them into traits here. Names are the paper's abbreviations in lower case
(Table 1 and Eqs. 1-10 of Xiong et al. 2017):

=====  ====  ===============================================================
name   unit  definition (paper's wording; where it gives none, our choice)
=====  ====  ===============================================================
aa     1     aspect ratio of the leaf's box (along its principal axes), long / short side
r      1     rectangularity: area / area of that box
ac     1     area convexity: area / convex hull area
pc     1     perimeter convexity: perimeter / convex hull perimeter
s      1     sphericity: 4 pi area / convex hull perimeter^2
e      1     eccentricity as the paper defines it: long / short axis of the ellipse with the
             region's second moments (MATLAB regionprops' ellipse), not the conic eccentricity
ff     1     form factor: 4 pi area / perimeter^2
par    1/m   perimeter / area
sfd    1     [not given] box-counting dimension of the outline (the margin and the cavities'
             edges), boxes of 1/2 .. 1/32
             of the leaf's larger bounding-box side, the grid anchored at the box corner
ifd    1     [not given] box-counting dimension of the filled leaf cropped to its bounding box,
             same boxes
c      1     circularity: inscribed circle radius / minimum enclosing circle radius
nic    1     number of inner cavities (holes of at least ``MIN_HOLE_AREA_M2``)
apic   m     average perimeter of the inner cavities (0 without cavities)
aaic   m2    average area of the inner cavities (0 without cavities)
tni    1     total number of indents: stretches of the outline between consecutive convex hull
             vertices (the paper's serration points) deeper than ``MIN_INDENT`` x half the
             box's short side (ours: 0.02, so that pixel noise is not an indent)
eni    1     effective indents: effectiveness depth / (short side / 2) > 0.3 (Eq. 10)
adi    m     average depth of the indents (0 without): farthest outline point from the hull chord
adei   m     average depth of the effective indents (0 without)
ave    1     average effectiveness over all indents (0 without)
=====  ====  ===============================================================

Area is the blade's less its cavities; perimeters are of the outer outline (the
paper: "the object's outer contour"). The "minimum circumscribed box" (and Eq.
10's "rows and cols" of it) is the bounding box along the leaf's principal axes
(of its second moments): the paper turns each leaf petiole-down and boxes it
upright, which is this box for a leaf whose midrib is an axis of symmetry,
without needing the petiole. Where the second moments have no principal
direction (their eigenvalues within ``ISOTROPIC`` of each other: a disc, a
square) the box is the minimum-area one (for a roundish leaf two orientations
of the minimum-area box give nearly the same area and very different aspect
ratios, so it is not used otherwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FEATURES = ("aa", "r", "ac", "pc", "s", "e", "ff", "par", "sfd", "ifd", "c",
            "nic", "apic", "aaic", "tni", "eni", "adi", "adei", "ave")
UNITS = {"par": "1/m", "apic": "m", "aaic": "m2", "adi": "m", "adei": "m"}  # the rest are "1"
CLASSES = ("mosaic", "semi_mosaic", "round")  # paper 003's three leaf shape classes

EFFECTIVE_INDENT = 0.3  # Eq. 10's threshold
MIN_INDENT = 0.02  # ours: an indent at least this effective counts (pixel noise does not)
MIN_HOLE_AREA_M2 = 0.5e-6  # ours: smaller holes are segmentation noise, filled as the paper does
BOX_FRACTIONS = (2, 4, 8, 16, 32)  # box sizes for the fractal dimensions: larger bbox side / these
ISOTROPIC = 1.02  # second moments closer than this have no principal direction to box along


def unit(name: str) -> str:
    return UNITS.get(name, "1")


@dataclass
class ShapeQuantities:
    """What the 19 traits are made of, for one flat leaf (metres)."""

    area: float  # the blade less its cavities
    perimeter: float  # of the outer outline
    hull_area: float
    hull_perimeter: float
    long_side: float  # of the box along the principal axes
    short_side: float
    moment_major: float  # eigenvalues of the region's second-moment (covariance) matrix
    moment_minor: float
    inscribed_radius: float
    enclosing_radius: float
    sfd: float  # box-counting dimensions (box_count_dimension)
    ifd: float
    indent_depths: list = field(default_factory=list)  # every stretch between consecutive hull vertices
    hole_areas: list = field(default_factory=list)  # cavities of at least MIN_HOLE_AREA_M2
    hole_perimeters: list = field(default_factory=list)


def traits(q: ShapeQuantities, min_indent: float = MIN_INDENT) -> dict[str, float]:
    """The 19 traits (module docstring) of a leaf's quantities."""
    half_short = q.short_side / 2
    depths = np.asarray(q.indent_depths, float)
    depths = depths[depths >= min_indent * half_short]
    eff = depths / half_short
    effective = depths[eff > EFFECTIVE_INDENT]
    return {
        "aa": q.long_side / q.short_side,
        "r": q.area / (q.long_side * q.short_side),
        "ac": q.area / q.hull_area,
        "pc": q.perimeter / q.hull_perimeter,
        "s": 4 * math.pi * q.area / q.hull_perimeter**2,
        "e": math.sqrt(q.moment_major / q.moment_minor) if q.moment_minor > 0 else float("inf"),
        "ff": 4 * math.pi * q.area / q.perimeter**2,
        "par": q.perimeter / q.area,
        "sfd": float(q.sfd),
        "ifd": float(q.ifd),
        "c": q.inscribed_radius / q.enclosing_radius,
        "nic": float(len(q.hole_areas)),
        "apic": float(np.mean(q.hole_perimeters)) if len(q.hole_perimeters) else 0.0,
        "aaic": float(np.mean(q.hole_areas)) if len(q.hole_areas) else 0.0,
        "tni": float(len(depths)),
        "eni": float(len(effective)),
        "adi": float(depths.mean()) if len(depths) else 0.0,
        "adei": float(effective.mean()) if len(effective) else 0.0,
        "ave": float(eff.mean()) if len(eff) else 0.0,
    }


def box_count_dimension(points_xy: np.ndarray, origin: np.ndarray, extent: float) -> float:
    """Slope of log(boxes occupied) against log(1 / box size), boxes of ``extent`` / BOX_FRACTIONS on a grid
    anchored at ``origin`` (sfd: points along the outline; ifd: points filling the leaf)."""
    sizes = extent / np.asarray(BOX_FRACTIONS, float)
    counts = []
    rel = np.asarray(points_xy, float) - origin
    for s, k in zip(sizes, BOX_FRACTIONS):
        idx = np.clip(np.floor(rel / s).astype(np.int64), -1, k + 1) + 1  # within a (k + 3)^2 grid
        counts.append(int(np.count_nonzero(np.bincount(idx[:, 0] * (k + 3) + idx[:, 1], minlength=(k + 3) ** 2))))
    slope, _ = np.polyfit(np.log(1.0 / sizes), np.log(counts), 1)
    return float(slope)
