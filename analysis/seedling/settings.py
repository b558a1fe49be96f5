"""The seedling analysis's settings (``--set seedling.NAME=VALUE``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SeedlingSettings:
    max_top_m: float = 0.40  # highest anything reaches above the world ground (the belt): nearest depth searched
    min_ground_m: float = 0.08  # the lowest surface that matters (the soil) is above this: farthest depth searched
    match_width_px: int = 1300  # wider pairs are matched 2x2-binned
    petiole_opening_m: float = 0.0045  # opening disc diameter: wider than a petiole, narrower than any blade part
    petiole_min_length_m: float = 0.008  # opening residue longer than this is petiole or stem where it is
    petiole_max_width_m: float = 0.003  # no wider than this
    depth_scale_m: float = 0.0013  # depth is smoothed over, and its second difference taken across, this distance
    depth_edge_m: float = 0.0006  # a second difference above this marks a leaf's edge over another leaf
    # (stereo noise: 99 % of a leaf's interior stays below 0.35 mm at 0.42 mm/px; a 3 mm step peaks near 1 mm)
    merge_m: float = 0.002  # fragments whose surfaces meet within this along their border are one leaf
    # (leaves overlap at least 3 mm apart in the scene; measured gaps between distinct leaves: 10-40 mm)
    min_leaf_area_m2: float = 150e-6  # the hub where the petioles meet (~100 mm2) is smaller, a young leaf larger
    min_fragment_px: int = 150
    reliable_share: float = 0.6  # a fragment whose surface agrees with fewer of its pixels is not judged on its own
    plane_threshold_m: float = 0.003  # soil disparities are noisy (dark): 1 mm median, 2.2 mm p90 at 0.42 mm/px
    soil_margin_m: float = 0.02  # the soil is looked for within this distance of the plant's outline (image)
    top_radius_m: float = 0.006  # the leaf's crest is refitted over this radius
    rim_min_m: float = 0.006  # the pot rim is 6..80 mm above the soil
    rim_max_m: float = 0.08
    surface_degree: int = 3
    shape_pixel_m: float | None = None  # raster of the flattened leaf (default: the image's resolution at the leaf)
    shape_traits: bool = True
    shape_classes: bool = True  # paper 003's shape class of each leaf from its traits (analysis.shape_classifier)
