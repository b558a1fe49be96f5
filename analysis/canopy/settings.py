"""The canopy analysis's settings (``--set canopy.NAME=VALUE``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class CanopySettings:
    depth_min_m: float = 0.3  # what the disparity search covers before the range is found
    depth_max_m: float = 4.0
    range_percentiles: tuple = (0.5, 99.5)  # the disparity search inside that: scene_range's, checked on the
    range_margin_px: int = 8  # tuning plots against their exact disparity (leaf tips included)
    disparity: str = "refined"  # "refined" (analysis.disparity.compute_disparity) or "sgbm" (paper 000's SGBM)
    block_size: int = 5
    uniqueness: int = 5  # paper 000
    median_ksize: int = 5  # paper 000's median filter on the depth map
    gap_median_ksize: int = 1  # median filter of the soil / plant mask the gap fraction counts (1: none)
    three_class_median_ksize: int = 3  # median filter of the soil / plant mask under the 3-class output
    mesh_step: int = 2  # px between mesh vertices
    giant_factor: float = 6.0
    roi_sizes_1280: tuple = (30, 20, 10)  # paper 000's ROI sizes, here for 1280 px wide images (scaled with the width)
    min_rois: int = 40
    min_soil_points: int = 500
    plausible_below_camera_m: float = 0.3  # plant heights must end this far below the camera
    three_class: bool = True
    three_class_stride: int = 2
    min_spike_pixels_1280: int = 60
    # Canny thresholds on the 5x5-Gaussian-blurred grey image for the local fits' edge rule; None (default):
    # no edge rule. The edges are mostly shadow and texture edges inside leaves, and dropping the ROIs they
    # touch leaves a sample of the visible leaves that is off by +-10 % in G (flatter in overcast light);
    # the RMS and depth-step rules already drop ROIs across two leaves. Chosen on seeds 100..104.
    canny: tuple | None = None
    roi_depth: str = "filled"  # local fits on the "filled" map or only on left-right "checked" pixels
    roi_overlap: bool = True  # ROIs every half size (4x as many on narrow leaves); False: paper 000's tiling
