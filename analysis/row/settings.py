"""The row analysis's settings (``--set geometry.NAME=VALUE``), with why each has its value."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..disparity import DisparitySettings, bare_settings

from .heatmap import HeatmapSettings
from .keypoints import BladeSettings


@dataclass
class RowSettings:
    background_cut_m: float = 0.93  # keep points nearer the camera path than this (midpoint of 0.55 m and 1.31 m rows)
    near_m: float = 0.15  # and farther than this
    sgbm_depth_range_m: tuple = (0.22, 2.0)  # depths matched (nearest leaf ~0.2 m; beyond the background row)
    disparity: str = "refined"  # the matcher's mode (analysis.disparity): "refined" or "bare" (the one SGBM call)
    disparity_fill: bool = False  # refined: fill the holes (a filled pixel is a guess; the voxels want measured ones)
    voxel_m: float = 0.01  # paper 001
    ground_threshold_m: float = 0.03  # paper 001
    ground_max_tilt_deg: float = 20.0  # paper 001
    sor_neighbours: int = 50  # paper 001
    sor_std_ratio: float = 1.0  # paper 001
    sor_regrow_m: float = 0.018  # outlier-rejected voxels this close to a kept one come back (a 1 cm grid's diagonal)
    sor_regrow_steps: int = 12  # ... repeatedly: a thin leaf tip is sparse, not stray; a floating stray stays out
    sor_piece_voxels: int = 20  # rejected pieces (linked at sor_regrow_m) of this many voxels come back loose (0: none)
    sor_piece_gap_m: float = 0.06  # ... when this near a kept cluster: a blade whose middle is hidden, not a stray
    cluster_tolerance_m: float = 0.05  # paper 001
    min_cluster_voxels: int = 400  # paper 001
    stem_band_m: tuple = (0.04, 0.30)  # heights where stems are looked for
    stem_cell_m: float = 0.02
    stem_min_level_share: float = 0.75  # a stem fills at least this share of the band's 1 cm levels
    stem_line_threshold_m: float = 0.008
    stem_max_tilt_deg: float = 15.0
    stem_merge_m: float = 0.045  # stems whose feet are this close are one (a leaf's upright base beside its stem)
    stem_seed_radius_m: float = 0.015
    stem_seed_top_m: float = 0.30  # voxels this near the stem line and below this height seed its plant
    stem_diameter_band_m: tuple = (0.05, 0.15)  # heights of the image rows the stem's width is measured on
    graph_edge_m: float = 0.025  # voxels this close are neighbours (the 26-neighbourhood of a 1 cm grid, and more)
    normal_penalty: float = 20.0  # path steps between voxels of differing normals cost (1 + this x (1 - |cos|))
    leaf_seeds: bool = True  # a measured leaf's midrib voxels start its plant's shortest paths too
    trace_leaves: bool = True  # follow each measured leaf beyond its straight part to its highest point
    trace_slab_m: float = 0.04  # ... through voxels this near its vertical plane
    trace_max_gap_m: float = 0.06  # ... over hidden stretches this long
    trace_claim_m: float = 0.012  # voxels this near a followed midrib are the leaf's plant's, for its height (0: none)
    trace_tops: bool = True  # each plant's top blade followed down both ways; the stem one way comes down onto owns it
    top_end_stem_m: float = 0.035  # ... a way that comes this near a stem line (horizontally) has met that stem
    top_min_drop_m: float = 0.08  # ... after coming down at least this far from the top
    top_collar_min_share: float = 0.3  # ... at a collar at least this share of the top's height (not the stem's foot)
    top_unassigned: bool = True  # ... also from pieces of the cloud no stem reached (a blade's base hidden)
    top_loose_gap_m: float = 0.20  # ... a loose piece's blade followed over hidden stretches this long
    top_max_blades_per_plant: int = 4  # ... and no more than this many blades followed per plant in the pair
    track_tolerance_m: float = 0.06  # a stem this close along the row to one seen in another pair is the same plant
    image_margin_px: int = 4  # a plant touching the image border (or SGBM's empty left band) is not whole
    height_above_cut_m: float = 0.05  # a plant cut only by the image's sides still gives its height, if its top is
    # this far above every cut pixel (negative: only whole views give heights)
    mesh_step_px: int = 2
    mesh_max_stretch: float = 4.0  # a mesh edge longer than this many pixel footprints spans a depth jump
    mls_neighbours: int = 24
    line_threshold_m: float = 0.005  # paper 002
    line_min_score: float = 0.8  # paper 002
    keypoint_band_px: int = 1  # pixels either side of the C-M segment sampled (a blade seen obliquely changes depth fast)
    stem_band_px: int = 2  # and of the C-S segment
    midrib_min_extent_m: float = 0.025  # a midrib fit's inliers span at least this
    midrib_max_miss_m: float = 0.01  # and its line passes this close to C's viewing ray
    default_stem_radius_px: float = 12.0  # when the plant's stem was not measured
    colour_mask: bool = True  # plant pixels must be plant-coloured (analysis.segment's HSV window)
    colour_keep_thin: bool = True  # ... with the thin blades and stem edges its 5x5 median removes given back
    min_intensity: float = 12.0  # pixels darker than this (5x5 mean, grey levels) are unlit background: no points
    leaf_merge_m: float = 0.01  # measurements of one plant's collars closer than this in height are one leaf
    views_skip_highest: int = 1  # plant height and width over a plant's whole views: skip this many extreme views
    leaf_top_max_rise: float = 0.20  # a followed leaf's top raises a plant's height at most this share over its
    # views' height (higher, the path strayed onto a neighbour's blade); negative: no limit
    top_min_from_stem_m: float = 0.10  # a view whose top is nearer its stem than this along the row gives the
    # plant's height only if every view's is (the top is a leaf's arch out to the side); 0: every view counts
    leaf_top_min_node: float = 0.4  # a followed leaf's top counts only if its collar is at least this share of the
    # views' height up the stem (a low leaf's path that reaches the top has strayed); 0: every leaf counts
    keypoints: str = "detector"  # the leaves' C-M-S keypoints: "detector" (the learned heatmaps of the left image),
    # "geometric" (stem and blade fits to the stereo points) or "annotations" (the simulator's truth: an oracle for
    # the 3D stage's upper bound, never a measurement)
    heatmap: HeatmapSettings = field(default_factory=HeatmapSettings)  # the learned detector's settings
    geometric: BladeSettings = field(default_factory=BladeSettings)  # the geometric detector's settings
    hull_from_views: bool = True  # convex hull over the plant's points of all its whole views, aligned on its stem
    area_from_views: bool = True  # surface area scaled by the 1 cm voxels the other whole views add to the best one

    def stereo(self, lo: int, num: int) -> DisparitySettings:
        """The matcher's settings for the disparities [lo, lo + num) of ``sgbm_depth_range_m``: refined (the left
        border matched and checked against the right view, only the scene's disparities searched) with SGBM's
        5 px blocks, P2 32, 10 % uniqueness and 100 px speckles, whose smoother depth along a blade fits its
        midrib line better than the pixelwise cost's; "bare" is the one SGBM call."""
        if self.disparity == "bare":
            return bare_settings(lo, num)
        if self.disparity != "refined":
            raise ValueError(f"row.disparity must be refined or bare, not {self.disparity!r}")
        return bare_settings(lo, num, method="refined", pad_left=True, search="auto", fill=self.disparity_fill)
