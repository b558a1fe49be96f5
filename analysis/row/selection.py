"""A pass's plants tracked along the row over its pairs, and each plant's traits chosen over its views."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


from ..traits import Trait
from . import geometry
from .pair import PairResult, PlantView
from .settings import RowSettings


@dataclass
class _Track:
    x_row: float
    views: list = field(default_factory=list)  # (pair index, plant index)


def select_pass(results: list[PairResult], offsets: list[float], kp_method: str, settings: RowSettings,
                camera: tuple = (0.0, 0.0)):
    """(tracks, trait rows, sources) of a pass's pair results: the plants tracked along the row, then each one's
    traits chosen over its views (also tests/bench/row_reselect.py). ``sources`` says which pair and view each
    sample's values came from, for the evaluation (``row_truth.truth_of``). ``camera``: the left camera's (x, y)
    in the head's frame, where the plants' positions are measured from (at the pass's first pair)."""
    tracks = _track_plants(results, offsets, settings.track_tolerance_m)
    start = camera[0] + (offsets[0] if offsets else 0.0)
    return (tracks, *_select(results, tracks, kp_method, settings, offsets, (start, camera[1])))


def _track_plants(results: list[PairResult], offsets: list[float], tol: float) -> list[_Track]:
    """Plants along the row: a stem is the plant of the nearest track within tol (stem x + odometry); a
    track seen in a third or less of the pairs of another within 2 tol is dropped (an echo of that one)."""
    tracks: list[_Track] = []
    for i, (r, off) in enumerate(zip(results, offsets)):
        for k, pv in enumerate(r.plants):
            if pv is None:
                continue
            x = pv.x_head + off
            near = [tr for tr in tracks if abs(tr.x_row - x) < tol and all(j != i for j, _ in tr.views)]
            if near:
                tr = min(near, key=lambda tr: abs(tr.x_row - x))
                tr.views.append((i, k))
                tr.x_row += (x - tr.x_row) / len(tr.views)
            else:
                tracks.append(_Track(x, [(i, k)]))
    tracks.sort(key=lambda tr: tr.x_row)
    # a second "stem" beside a plant's (a leaf's upright base) in one or two pairs is an echo of that plant, not
    # a plant: a real neighbour is seen in about as many pairs as the plant itself
    return [b for b in tracks if not any(a is not b and abs(a.x_row - b.x_row) < 2 * tol
                                         and len(a.views) >= 3 * len(b.views) for a in tracks)]


PLANT_METHODS = {
    "plant_height": ("m", ("paper 001 PPH: top of the plant's points above the RANSAC ground plane (5 extreme points "
                           "skipped) in each pair that sees the plant whole or cuts it only at the image's sides, over "
                           "5 cm below its top; of the views whose top is 10 cm or more from the stem along the row "
                           "(all if none is), the highest after skipping "
                           "the highest one (with 4 or more views); raised to the highest of its measured leaves' tops, "
                           "each leaf followed from its straight part through the cloud in its vertical plane (median "
                           "over the pairs that followed it), by at most 20 %, of the leaves whose collar is at least "
                           "40 % of that height up the stem")),
    "plant_width": ("m", ("paper 001 PPW: extent across the row (horizontal, perpendicular to travel) of the plant's "
                          "points (5 extreme points skipped), nearest and farthest edge each over the pairs that see "
                          "the plant whole (the most extreme view skipped with 4 or more); one side seen")),
    "convex_hull_volume": ("m3", ("Qhull convex hull of the plant's points and its stem's foot on the ground; with "
                                  "several whole views, of its points from all of them aligned on its stem (if larger)")),
    "surface_area": ("m2", ("paper 001 PSA: moving-least-squares smoothing (k=24 planes) then a mesh over the image "
                            "grid (2 px), depth jumps cut; stem triangles counted twice (one side of the cylinder seen); "
                            "with several whole views, scaled by the share of 1 cm voxels the other views (aligned on "
                            "its stem) add")),
    "stem_diameter": ("m", ("paper 001's image width scaled by distance, automated: the stem's plant-coloured "
                            "silhouette on the image rows 5-15 cm above the ground (median half-width per side), "
                            "radius = distance of the edge rays to the stem axis; median over the pairs that "
                            "measured the stem")),
}


POSITION_METHODS = {
    "along": ("paper 001's plant map: the stem axis's foot on the RANSAC ground, along the travel from the left "
              "camera at the pass's first pair (each pair placed by its distance_m; median over the plant's views)"),
    "across": ("horizontal distance of the stem axis's foot from the camera path, across the travel (median over "
               "the plant's views)"),
}


def _select(results, tracks, kp_method: str, s: RowSettings, offsets=None, start=(0.0, 0.0)):
    """Trait rows per plant and leaf, and where each sample's values came from: a plant's (pair, plant in it,
    the pair and plant its height came from), a leaf's (pair, leaf in it)."""
    measured, sources = [], {}
    n = 0
    for tr in tracks:
        # the plant's leaves, from every pair that measured them
        lv = [(results[j].leaves[q], j) for j, kk in tr.views for q in range(len(results[j].leaves))
              if results[j].leaves[q].plant == kk]
        whole = [(results[i].plants[k].centring_px, i, k) for i, k in tr.views if results[i].plants[k].whole]
        if not whole and not lv:
            continue
        name = f"plant_{n:02d}"
        n += 1
        lv.sort(key=lambda x: x[0].node_height)
        groups: list[list] = []  # one leaf measured in several pairs
        for leaf, j in lv:
            if groups and leaf.node_height - groups[-1][-1][0].node_height < s.leaf_merge_m:
                groups[-1].append((leaf, j))
            else:
                groups.append([(leaf, j)])
        if whole:  # plant traits only from a view that shows all of the plant
            _, i, k = min(whole)
            pv = results[i].plants[k]
            values = dict(pv.traits)
            views = [results[j].plants[q] for _, j, q in whole]
            # (height, pair, plant in that pair) of the views; and, as a top standing over a neighbour is reached by
            # following its leaf, not by paths from the stem, each leaf's top: the (upper) median over the pairs
            # that followed it (one may stray onto a crossing blade)
            hv = [(results[j].plants[q].traits["plant_height"], j, q, results[j].plants[q].top_from_stem_m)
                  for j, q in tr.views if "plant_height" in results[j].plants[q].traits]
            tops = [sorted((lf.top, j, lf.plant, lf.node_height) for lf, j in g if np.isfinite(lf.top)) for g in groups]
            values["plant_height"], hj, hq = height_over_views(hv, [t[len(t) // 2] for t in tops if t], s)
            radii = [results[j].plants[q].stem_radius for j, q in tr.views if results[j].plants[q].stem_radius > 0]
            if "stem_diameter" in values and radii:  # the stem does not sway: every pair that measured it counts
                values["stem_diameter"] = 2 * float(np.median(radii))
            values["plant_width"] = (_extreme([v.across_m[1] for v in views], s.views_skip_highest)
                                     + _extreme([-v.across_m[0] for v in views], s.views_skip_highest))
            if len(views) > 1 and (s.hull_from_views or s.area_from_views):
                merged, own = _merged_points(results, whole, pv, i, k)
                if s.hull_from_views and len(merged) >= 4:
                    values["convex_hull_volume"] = max(values["convex_hull_volume"], geometry.convex_hull_volume(merged))
                if s.area_from_views and len(own):
                    gain = len(np.unique(np.floor(merged / s.voxel_m).astype(np.int64), axis=0)) / len(
                        np.unique(np.floor(own / s.voxel_m).astype(np.int64), axis=0))
                    values["surface_area"] *= max(1.0, gain)
            for trait, value in values.items():
                unit, method = PLANT_METHODS[trait]
                measured.append(Trait(name, trait, float(value), unit, method))
            sources[name] = ("plant", i, k, hj, hq)
            bases = [(results[j].plants[q].base, (offsets or [0.0] * len(results))[j]) for j, q in tr.views]
            along = float(np.median([b[0] + off for b, off in bases])) - start[0]
            across = abs(float(np.median([b[1] for b, _ in bases])) - start[1])
            measured.append(Trait(name, "position_along_row", along, "m", POSITION_METHODS["along"]))
            measured.append(Trait(name, "position_across_row", across, "m", POSITION_METHODS["across"]))
        for q, grp in enumerate(groups):
            leaf, j = min(grp, key=lambda x: x[0].centring_px)
            lname = f"{name}/leaf_{q:02d}"
            measured.append(Trait(lname, "leaf_angle", leaf.leaf_angle, "deg",
                                  "paper 002: angle between the RANSAC 3D line (5 mm, score > 0.8) fitted to the stereo "
                                  "points along C-M and the plant's stem line (C-S fit must score > 0.8 too); "
                                  f"{kp_method}"))
            measured.append(Trait(lname, "node_height", leaf.node_height, "m",
                                  "paper 002: height above the RANSAC ground of the collar C (its viewing ray meeting "
                                  f"the stem axis); {kp_method}"))
            sources[lname] = ("leaf", j, results[j].leaves.index(leaf))
    return measured, sources


def _merged_points(results, whole, ref: PlantView, i: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(the plant's points from all its whole views, each moved so its stem meets ref's; ref's own points).

    The stem is the per-pair rigid correction: it does not sway, and its position in each pair's head frame
    places that pair along the row better than the odometry's centimetres."""
    pts, own = [], np.zeros((0, 3))
    for _, j, q in whole:
        r, pv = results[j], results[j].plants[q]
        if r.points is None:
            continue
        shift = np.array([ref.x_head - pv.x_head, ref.stem_line.point[1] - pv.stem_line.point[1], 0.0])
        pts.append(r.points[r.point_plant == q] + shift)
        if (j, q) == (i, k):
            own = pts[-1]
    return (np.concatenate(pts) if pts else np.zeros((0, 3))), own


def height_over_views(views: list[tuple], leaf_tops: list[tuple], s: RowSettings) -> tuple:
    """The plant's height as (value, pair, plant in that pair), from its views' (value, pair, plant, top's
    distance from the stem along the row) and its leaves' tops (value, pair, plant[, collar height]).

    The views whose top is at least ``top_min_from_stem_m`` out from the stem count (all of them if none is):
    a maize plant's top is the arch of a leaf out to the side, and a view whose top is over the stem has lost
    it behind a nearer leaf, or has a neighbour's leaf crossing above. Of those, the highest after skipping
    ``views_skip_highest`` as ``_extreme``, raised to the highest leaf top at most ``leaf_top_max_rise`` above
    it: a followed leaf reaches a top that no view's paths from the stem do, but one rising far over the views'
    height has strayed onto a neighbour's blade (a limit of 10 % would also drop real tops rising 10-19 %).

    A leaf's top counts only if its collar is at least ``leaf_top_min_node`` of the views' height up the stem: in
    the simulator's maize a leaf whose collar is below 20 % of the plant's height cannot reach 90 % of it even
    held straight, so a low leaf's path that gets there has strayed.
    """
    away = [v for v in views if not v[3] < s.top_min_from_stem_m] or views
    v = sorted(away, reverse=True)
    best = v[min(s.views_skip_highest, (len(v) - 1) // 3)][:3]
    limit = math.inf if s.leaf_top_max_rise < 0 else best[0] * (1 + s.leaf_top_max_rise)
    floor = s.leaf_top_min_node * best[0]
    return max([best] + [t[:3] for t in leaf_tops if t[0] <= limit and not (len(t) > 3 and t[3] < floor)])


def _extreme(values: list[float], skip: int) -> float:
    """The highest value after skipping the ``skip`` highest, with 4 or more values (3 or fewer: the highest).

    Each view sees the plant from a different place along the row, so its top (or far edge) may hide behind
    leaves in one view and show in another, while one view's segmentation may give it a neighbour's leaf."""
    v = sorted(values, reverse=True)
    return float(v[min(skip, (len(v) - 1) // 3)])  # 1-3 values: none skipped; 4-6: up to 1
