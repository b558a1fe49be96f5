"""The multiview analysis's settings (``--set multiview.NAME=VALUE``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class MultiviewSettings:
    # The box carved (m, world frame: x0, x1, y0, y1, z0, z1); None: the workspace the log records (ROMI's
    # metadata/images.json), else a box about the cameras' centre (box_radius_m, box_height_m).
    box_m: tuple | None = None
    box_radius_m: float = 0.1  # without a box or workspace: half the box's width about the cameras' centre (m)
    box_height_m: float = 0.4  # without a box or workspace: the box's height, centred at the cameras' (m)
    # The plant mask of each view (a `phenorig segment --method` name). A voxel must be in every view's mask,
    # so a thin stalk the 5x5 median drops in a few views is carved away: hsv_thin keeps the thin parts.
    segmenter: str = "hsv_thin"
    voxel_m: float = 0.0005  # the finest voxel of the carving
    coarse_voxel_m: float = 0.004  # carving starts here and halves the voxel down to voxel_m
    # A voxel stays when it projects within this many pixels of the mask (plus its own projected radius) in
    # every view that sees it but max_misses: slack for pose and mask errors of a pixel or two (on synthetic
    # scenes with 0.05 deg / 0.5 mm pose noise 1.5 px carves thin fruits away, 3.5 px merges neighbours).
    tolerance_px: float = 2.5
    max_misses: int = 2  # views that may miss a kept voxel (a view where the plant is hidden or badly masked)
    min_views: int = 10  # a voxel in frame in fewer views is dropped (unconstrained)
    # Skeleton: the carved voxels cut into slices of geodesic distance from the lowest voxel, each slice's
    # connected parts one node.
    slice_m: float = 0.002
    min_component_voxels: int = 200  # carved parts smaller than this (specks) are dropped
    # A carved part apart from the plant (a fruit whose stalk, under a pixel wide, the masks missed) is joined
    # to the nearest plant voxel when it is at most this far from it (m).
    bridge_m: float = 0.008
    # A side branch of the main stem reaching less far than this from its stem node is noise, not an organ (m).
    min_organ_length_m: float = 0.008
    # The stem starts above the run of slices at its base wider than this (equivalent radius, m: a rosette or a
    # pot in the box); nothing below it is an organ.
    stem_max_radius_m: float = 0.004
    # A side branch forking within this distance of the stem (m) into two that each reach min_organ_length_m
    # is two organs whose nodes lie too close for the slices to part them; 0: never split.
    organ_split_m: float = 0.006
    # An organ whose carved cross-section (voxel volume per length) is above this many times the median organ's
    # is a leaf blade (a cauline leaf beside the branch it subtends), not an organ of the count; 0: keep all.
    leaf_section: float = 2.0
    # An organ's direction: its skeleton from the stem out to this length (m).
    organ_direction_m: float = 0.01
    stem_tangent_m: float = 0.02  # the stem's local direction over this length about each organ (m)
    # The turning sense of the divergence angle about the upward stem: "ccw" (seen from above), "cw", or
    # "auto": the sense in which the median angle is below 180 deg (the phyllotactic spiral's own sense).
    angle_sense: str = "auto"
    # Also the turntable analysis's plant and leaf traits (height, width, hull volume, leaf area and tilt, each
    # leaf's size, leaf-base internodes) of the carved plant, their methods marked multiview_carve.
    turntable_traits: bool = True
