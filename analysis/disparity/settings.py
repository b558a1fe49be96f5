"""The refined matcher's settings: one parameter set, checked on construction (a bad value is a one-line error)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2

from protocol.errors import UserError


@dataclass(frozen=True)
class DisparitySettings:
    """One parameter set for every scene; tuned on the Middlebury *right* views (see analysis/middlebury.py)."""

    # "refined": every step below; "bare": the one SGBM call of analysis.stereo.sgbm_disparity (block_size,
    # p1, p2, uniqueness, speckle_*, lr_max_diff as SGBM's own check, mode, search; no padding, fill or filter),
    # for a cheap preview: bare_settings() gives its usual values
    method: str = "refined"
    min_disparity: int = 0  # at full resolution
    num_disparities: int = 64  # a multiple of 16, at full resolution (halved, rounded up to 16, when binning)
    binning: int = 1  # 1, or 2 for 2x2 mean binning before matching
    color: bool = False  # SGBM on all three channels; gray matched better on every tuning view
    block_size: int = 1  # 1 = Hirschmueller's pixelwise Birchfield-Tomasi cost; larger blocks fattened edges
    p1: int = 8  # SGBM smoothness penalties, multiplied by channels * block_size**2
    p2: int = 24
    mode: str = "3way"  # "3way" (OpenCV's fastest; also the most accurate here), "sgbm" (5 paths), "hh" (8 paths)
    uniqueness: int = 5  # percent margin of the best cost over the second best (paper 000's value)
    pre_filter_cap: int = 31
    pad_left: bool = True  # match SGBM's otherwise empty left border
    # "auto": search only the disparities the scene has (scene_range: a 1/4-size pass over the given range),
    # "given": the whole given range. A rig's range comes from a generous depth interval, so auto is usually
    # several times narrower, and SGBM's time is proportional to the disparities searched
    search: str = "auto"
    search_percentiles: tuple = (0.1, 99.9)  # scene_range: of the 1/4-size pass's disparities ...
    search_margin: int = 16  # ... widened by this many full-size px (8 missed cones' far wall: 5.5 px, seen as 18)
    # "internal": SGBM's own check, the right view's disparities from the left view's aggregated costs
    # (Hirschmueller 2008), which OpenCV always applies (a disp12MaxDiff below 1 acts as 1); "full": also a
    # second SGBM of the mirrored pair, every pixel checked against the right view matched on its own (more
    # accurate, 1.6 times the time; the canopy and seedling analyses, tuned with it, ask for it). Without it the
    # right view is matched on its own over the left border band only (_right_view_at_left_border)
    lr_check: str = "internal"
    lr_max_diff: float = 1.0  # px
    speckle_window: int = 20  # px at the matched resolution; 0 = off
    speckle_range: float = 2.0  # px
    fill: bool = True
    fill_method: str = "guided"  # "guided" (colour-guided nearest of 4 directions) or "directions" (Hirschmueller)
    fill_directions: int = 8  # for "directions": 8, or 4 (horizontal and vertical only)
    guided_alpha: float = 0.3  # for "guided": grey levels per pixel of distance in the candidate score
    guided_beta: float = 4.0  # for "guided", occluded pixels: grey levels per px of disparity above the lowest
    edge_filter: str = "median"  # after filling: "median" (5x5, filled pixels and rim), "wmf" (whole map), "none"
    wmf_radius: int = 4  # for "wmf": cv2.ximgproc.weightedMedianFilter guided by the left image
    wmf_sigma: float = 25.0
    # then (with "median"): a colour-weighted median at the disparity edges only (fill.edge_median): pixels
    # whose 3x3 neighbourhood spans more than edge_median_px (0 = off), over samples every edge_median_step px
    # within edge_median_radius, weighted exp(-grey difference / edge_median_sigma)
    edge_median_px: float = 1.5
    edge_median_radius: int = 4
    edge_median_step: int = 2
    edge_median_sigma: float = 12.0

    def __post_init__(self):
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise UserError(f"num_disparities must be a positive multiple of 16, not {self.num_disparities}")
        if self.edge_median_px < 0 or self.edge_median_step < 1 or self.edge_median_radius < self.edge_median_step:
            raise UserError("edge_median_px must be 0 or more and edge_median_radius at least edge_median_step (>= 1)")
        if self.min_disparity < 0:
            raise UserError(f"min_disparity must be 0 or more, not {self.min_disparity}")
        for name, value, allowed in (("method", self.method, ("refined", "bare")),
                                     ("binning", self.binning, (1, 2)), ("mode", self.mode, tuple(MODES)),
                                     ("lr_check", self.lr_check, ("internal", "full")),
                                     ("search", self.search, ("auto", "given")),
                                     ("fill_method", self.fill_method, ("guided", "directions")),
                                     ("fill_directions", self.fill_directions, (4, 8)),
                                     ("edge_filter", self.edge_filter, ("median", "wmf", "none"))):
            if value not in allowed:
                raise UserError(f"{name} must be one of {', '.join(map(str, allowed))}, not {value!r}")


MODES = {"hh": cv2.STEREO_SGBM_MODE_HH, "sgbm": cv2.STEREO_SGBM_MODE_SGBM, "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY}


def settings_for_depths(rect, depth_min_m: float, depth_max_m: float, **overrides) -> DisparitySettings:
    """DisparitySettings searching the disparities of that depth range for a ``stereo.Rectifier``."""
    lo, num = rect.disparity_range(depth_min_m, depth_max_m)
    return DisparitySettings(min_disparity=lo, num_disparities=num, **overrides)


def bare_settings(min_disparity: int = 0, num_disparities: int = 128, **overrides) -> DisparitySettings:
    """The bare SGBM call's parameters (5 px blocks, P1/P2 8/32, uniqueness 10 %, OpenCV's speckle filter over
    100 px): the cheapest map, with holes, no left border and fattened edges; what the live view shows."""
    base = dict(method="bare", min_disparity=min_disparity, num_disparities=num_disparities, block_size=5, p1=8,
                p2=32, uniqueness=10, speckle_window=100, speckle_range=2.0, search="given", pad_left=False,
                fill=False, edge_filter="none")
    return DisparitySettings(**{**base, **overrides})
