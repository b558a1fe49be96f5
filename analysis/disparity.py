"""The refined disparity matcher: SGBM plus the checks and fills that make its map dense and right.

``compute_disparity(left, right, settings)`` is the one call the rest of the
project needs. Inputs: a *rectified* pair, uint8, gray (HxW) or colour
(HxWx3, either channel order as long as both images agree), the same size.
Output: HxW float32 disparity of the left view in pixels **at the input's full
resolution** (with 2x2 binning the map is matched at half size, then scaled x2
and upsampled), NaN where there is no disparity. Pixel (x, y) of the left
image matches (x - d, y) of the right.

Usage::

    from analysis.disparity import DisparitySettings, compute_disparity
    disp = compute_disparity(left_rect, right_rect, DisparitySettings(min_disparity=lo, num_disparities=num))
    # or: settings_for_depths(rectifier, z_min_m, z_max_m) for the range of a depth interval

Steps (defaults; each measured on the tuning views, figures in tests/bench/bench_stereo.py):

1. gray conversion; the given range narrowed to the disparities the scene has
   (``scene_range``: a bare SGBM of the pair at 1/4 size, 0.1-99.9 percentiles
   plus 16 px; ``search="given"`` keeps it whole). A rig's range comes from a
   generous depth interval and SGBM's time is proportional to it;
2. optional 2x2 mean binning (paper 000 matched its 1 m field pairs binned);
   both images padded by the search range on the left (and
   8 px on the right), so SGBM's otherwise empty left border is matched too;
3. SGBM (OpenCV 3-way, pixelwise Birchfield-Tomasi cost, P1=8, P2=24,
   uniqueness 5 %, 1/16 px parabola sub-pixel) of the left view, with SGBM's own
   left-right check: the right view's disparities taken from the same aggregated
   costs (Hirschmueller 2008), a left pixel kept if one of them points back
   within 1 px. OpenCV always applies it (its code turns a disp12MaxDiff below 1
   into 1);
4. a check against the right view matched on its own, by the same matcher on
   the mirrored, swapped pair: d_L(x) kept only if |d_L(x) - d_R(x - d_L(x))|
   <= 1 px. By default only in the left border band, where SGBM's own check has
   no right pixel to look at (a crop about a fifth of a pass wide at 1280 px);
   with ``lr_check="full"`` everywhere, a whole second pass: slower but more
   accurate (docs/benchmarks.md, bench_stereo), and what the canopy and seedling
   analyses use;
5. speckle filter (cv2.filterSpeckles: blobs under 20 px, 2 px range);
6. hole filling: each hole takes the disparity of the nearest valid pixel in
   one of 4 directions, the one most like it in colour (plus distance); holes
   of a scanline run with a nearer surface on their right (occlusions, after
   Hirschmueller 2008) are pushed to the background (``fill_holes_guided``).
   Hirschmueller's own 8-direction rule is ``fill_method="directions"``;
7. a 5x5 median over the filled pixels and their rim, which removes the
   streaks a directional fill leaves (matched pixels are left alone, so thin
   structures survive).

Option ``edge_filter="wmf"``: instead of 7, an edge-aware weighted median
(cv2.ximgproc.weightedMedianFilter, radius 4, guided by the left image) over
the *whole* map, which also mends matched pixels: better on all four
Middlebury scenes (cones 2.5 % instead of 3.3 %) but it takes 0.66 s at 1280x1024,
over three times the default's 0.19 s, so it is not the default. The
colour-guided fill (6) is what keeps the default edge-aware.

``phenorig disparity LEFT RIGHT --out DISP.pfm`` runs it on two image files;
``read_pfm``/``write_pfm`` keep NaN and follow the PFM spec (rows bottom to top).
"""

from __future__ import annotations

import contextlib
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from protocol.errors import UserError
from protocol.outpath import atomic_write, check_output

from .stereo import ImageSizeError, SgbmParams, sgbm_disparity


class DisparityFileError(UserError):
    """An input image that cannot be read or an output path that cannot be written."""


@dataclass(frozen=True)
class DisparitySettings:
    """One parameter set for every scene; tuned on the Middlebury *right* views (see analysis/middlebury.py)."""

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

    def __post_init__(self):
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise UserError(f"num_disparities must be a positive multiple of 16, not {self.num_disparities}")
        if self.min_disparity < 0:
            raise UserError(f"min_disparity must be 0 or more, not {self.min_disparity}")
        for name, value, allowed in (("binning", self.binning, (1, 2)), ("mode", self.mode, tuple(_MODES)),
                                     ("lr_check", self.lr_check, ("internal", "full")),
                                     ("search", self.search, ("auto", "given")),
                                     ("fill_method", self.fill_method, ("guided", "directions")),
                                     ("fill_directions", self.fill_directions, (4, 8)),
                                     ("edge_filter", self.edge_filter, ("median", "wmf", "none"))):
            if value not in allowed:
                raise UserError(f"{name} must be one of {', '.join(map(str, allowed))}, not {value!r}")


_MODES = {"hh": cv2.STEREO_SGBM_MODE_HH, "sgbm": cv2.STEREO_SGBM_MODE_SGBM, "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY}


@dataclass
class DisparityResult:
    disparity: np.ndarray  # final map (filled and filtered if asked), float32, NaN invalid
    checked: np.ndarray  # after the left-right check and speckle filter, before filling
    holes: np.ndarray  # bool: no disparity before filling (SGBM, left-right check or speckle filter)
    seconds: dict
    searched: tuple[int, int]  # (min_disparity, num_disparities) SGBM searched, full-resolution pixels
    # of the matched pixels checked against the right view matched on its own (all with lr_check="full", the left
    # border band without), the share that agreed: low for a swapped or unrectified pair, whose SGBM map is
    # consistent with its own costs all the same
    right_view_agreement: float = 1.0


def settings_for_depths(rect, depth_min_m: float, depth_max_m: float, **overrides) -> DisparitySettings:
    """DisparitySettings searching the disparities of that depth range for a ``stereo.Rectifier``."""
    lo, num = rect.disparity_range(depth_min_m, depth_max_m)
    return DisparitySettings(min_disparity=lo, num_disparities=num, **overrides)


def compute_disparity(left: np.ndarray, right: np.ndarray, settings: DisparitySettings | None = None) -> np.ndarray:
    """Left-view disparity of a rectified pair: HxW float32 pixels at full resolution, NaN where invalid.

    ``left``/``right``: uint8, HxW gray or HxWx3 colour (RGB or BGR, the same for both), one size.
    ``settings``: at least ``min_disparity`` and ``num_disparities`` (full-resolution pixels, a
    multiple of 16); the defaults are the tuned ones. With ``fill`` (default) every pixel gets a
    value; with ``fill=False`` pixels that failed the left-right check or the speckle filter are NaN.
    Raises ImageSizeError (a UserError) for mismatched or non-uint8 images.
    """
    return compute_disparity_details(left, right, settings or DisparitySettings()).disparity


def compute_disparity_details(left: np.ndarray, right: np.ndarray, s: DisparitySettings) -> DisparityResult:
    _check_pair(left, right)
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    full_h, full_w = left.shape[:2]
    guide = np.ascontiguousarray(left[:, :, 0] if left.ndim == 3 and left.shape[2] == 1 else left)  # colour kept
    left, right = _prepare(left, s), _prepare(right, s)
    lo, num = s.min_disparity, s.num_disparities
    if s.search == "auto":
        t = _tick(seconds, "prepare", t)
        lo, num = scene_range(left, right, lo, num, s.search_percentiles, s.search_margin)
        t = _tick(seconds, "scene_range", t)
    searched = (lo, num)  # full-resolution pixels
    if s.binning == 2:
        left, right, guide = _bin2(left), _bin2(right), _bin2(guide)
        lo, num = lo // 2, max(16, int(np.ceil(num / 32.0)) * 16)
    t = _tick(seconds, "prepare", t)
    channels = 1 if left.ndim == 2 else left.shape[2]
    matcher = _matcher(s, lo, num, channels)
    matcher.setDisp12MaxDiff(max(1, round(s.lr_max_diff)))  # SGBM's own check (always on in OpenCV)
    raw_left = _sgbm(matcher, left, right, lo, num, s.pad_left)
    if s.lr_check == "full":  # after the left's, not beside it: SGBM's 3-way mode already uses both cores
        raw_right = _sgbm(matcher, right[:, ::-1].copy(), left[:, ::-1].copy(), lo, num, s.pad_left)[:, ::-1]
        band = left.shape[1]
    else:
        raw_right, band = _right_view_at_left_border(matcher, left, right, lo, num, s.pad_left)
    t = _tick(seconds, "sgbm", t)  # both views
    holes = raw_left < lo * 16
    agreement = 1.0
    if band:
        consistent, inside = _left_right_consistent(raw_left[:, :band], raw_right[:, :band], lo, s.lr_max_diff)
        matched = ~holes[:, :band] & inside  # a match inside the right image
        agreement = float((matched & consistent).sum() / max(1, matched.sum()))
        holes[:, :band] |= ~consistent
    if s.speckle_window > 0:
        holes |= _speckles(raw_left, holes, s.speckle_window, s.speckle_range)
    checked = raw_left.astype(np.float32) * np.float32(1 / 16)
    checked[holes] = np.nan
    t = _tick(seconds, "check", t)
    out = checked
    if s.fill:
        if s.fill_method == "guided":
            out = fill_holes_guided(checked, guide, s.guided_alpha, s.guided_beta)
        else:
            out = fill_holes(checked, s.fill_directions)
        t = _tick(seconds, "fill", t)
        if s.edge_filter != "none":
            out = _edge_filter(out, holes, guide, s)
            t = _tick(seconds, "edge_filter", t)
    if s.binning == 2:
        out, checked = _unbin2(out, full_h, full_w), _unbin2(checked, full_h, full_w)
        holes = ~np.isfinite(checked)
        _tick(seconds, "unbin", t)
    return DisparityResult(out, checked, holes, seconds, searched, agreement)


SCENE_RANGE_SCALE = 4  # the range-finding pass matches a 1/4-size pair: 1/64 of the full search's work


def scene_range(left: np.ndarray, right: np.ndarray, lo: int, num: int,
                percentiles=DisparitySettings.search_percentiles,
                margin: int = DisparitySettings.search_margin) -> tuple[int, int]:
    """(min_disparity, num_disparities) inside [lo, lo + num) that cover the pair's surfaces.

    A bare SGBM (5 px blocks) of the pair shrunk to 1/4, the ``percentiles`` of its disparities (the
    ends are its mismatches) widened by ``margin`` full-size px and rounded up to a multiple of 16. With
    fewer than 100 matched pixels the given range is kept. The 1/4-size pass misplaces small, thin or
    far surfaces by a few of its pixels: on Middlebury cones given 128 disparities, the 0.5-99.5
    percentiles plus 8 px started the range at 10 px, above the far wall's 5.5 px (bad pixels 3.07 ->
    3.13 %); the defaults cover all four scenes. The canopy keeps 0.5-99.5 plus 8: on its 1280x1024
    tuning plots 100-103 that covered every surface's exact disparity, leaf tips included (highest
    86-89 px, range ends 92-99), in 48 of the depth interval's 256 disparities.
    """
    k = SCENE_RANGE_SCALE
    small = [cv2.resize(i if i.ndim == 2 else cv2.cvtColor(i, cv2.COLOR_BGR2GRAY), None, fx=1 / k, fy=1 / k,
                        interpolation=cv2.INTER_AREA) for i in (left, right)]
    lo_k, hi_k = lo // k, int(np.ceil((lo + num) / k))
    d = sgbm_disparity(*small, SgbmParams(lo_k, max(16, int(np.ceil((hi_k - lo_k) / 16)) * 16), 5, 10))
    d = d[np.isfinite(d)]
    if len(d) < 100:
        return lo, num
    d_lo, d_hi = np.percentile(d, percentiles) * k
    new_lo = max(lo, int(d_lo) - margin)
    new_num = max(16, int(np.ceil((d_hi + margin - new_lo) / 16)) * 16)
    if new_num >= num:
        return lo, num
    return min(new_lo, lo + num - new_num), new_num


def _tick(seconds: dict, name: str, t0: float) -> float:
    t1 = time.perf_counter()
    seconds[name] = seconds.get(name, 0.0) + t1 - t0
    return t1


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    for name, img in (("left", left), ("right", right)):
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim not in (2, 3) or (
                img.ndim == 3 and img.shape[2] not in (1, 3)):
            desc = f"{img.dtype} array of shape {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
            raise ImageSizeError(f"{name} image must be uint8 gray (HxW) or colour (HxWx3), not a {desc}")
    if left.shape[:2] != right.shape[:2]:
        raise ImageSizeError(f"left image is {left.shape[1]}x{left.shape[0]}, right is {right.shape[1]}x{right.shape[0]}")
    if left.ndim != right.ndim or (left.ndim == 3 and left.shape[2] != right.shape[2]):
        raise ImageSizeError("left and right images must both be gray or both colour")


def _prepare(img: np.ndarray, s: DisparitySettings) -> np.ndarray:
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and not s.color:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(img)


def _bin2(img: np.ndarray) -> np.ndarray:
    """2x2 mean binning (odd last row/column dropped)."""
    h, w = img.shape[:2]
    img = img[: h - h % 2, : w - w % 2]
    return cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)


def _unbin2(disp: np.ndarray, h: int, w: int) -> np.ndarray:
    """A half-resolution disparity map back to full resolution and full-resolution pixels."""
    up = cv2.resize(disp * 2.0, (disp.shape[1] * 2, disp.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
    out = np.full((h, w), np.nan, np.float32)
    out[: up.shape[0], : up.shape[1]] = up
    if up.shape[0] < h:
        out[up.shape[0]:, : up.shape[1]] = up[-1:]
    if up.shape[1] < w:
        out[:, up.shape[1]:] = out[:, up.shape[1] - 1: up.shape[1]]
    return out


def _matcher(s: DisparitySettings, lo: int, num: int, channels: int):
    bs = s.block_size
    return cv2.StereoSGBM_create(
        minDisparity=lo, numDisparities=num, blockSize=bs, P1=s.p1 * channels * bs * bs,
        P2=s.p2 * channels * bs * bs, disp12MaxDiff=-1, preFilterCap=s.pre_filter_cap,
        uniquenessRatio=s.uniqueness, speckleWindowSize=0, speckleRange=0, mode=_MODES[s.mode])


_RIGHT_PAD = 8


def _sgbm(matcher, left: np.ndarray, right: np.ndarray, lo: int, num: int, pad: bool) -> np.ndarray:
    """SGBM disparity in 1/16 px (int16; below lo * 16 = invalid); with ``pad`` the left border is matched too."""
    p = lo + num if pad else 0
    q = _RIGHT_PAD if pad else 0  # SGBM's last columns come out wrong (disparity 0): match a few spare ones
    w = left.shape[1]
    if p:
        left = cv2.copyMakeBorder(left, 0, 0, p, q, cv2.BORDER_REPLICATE)
        right = cv2.copyMakeBorder(right, 0, 0, p, q, cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(matcher.compute(left, right)[:, p:p + w])


BORDER_RUN_IN = 32  # px of the cropped right-view pass that the horizontal paths need before its columns count


def _right_view_at_left_border(matcher, left: np.ndarray, right: np.ndarray, lo: int, num: int, pad: bool):
    """(right view's 1/16 px disparities in columns 0..band-1, band): the right view matched on its own where
    SGBM's own check cannot look, the left border band whose matches may fall left of the right image.

    SGBM's own check takes the right view's disparities from the left view's costs, so a left pixel whose match
    lies outside the right image (the padding matched it against replicated columns) has nothing to be checked
    against and keeps a made-up disparity. Only the first lo + num columns can match that far left; the mirrored
    pair is matched over a crop that covers them, about a fifth of a second pass at 1280 px.
    """
    if not pad:
        return None, 0
    w = left.shape[1]
    band = min(w, lo + num)
    c0 = max(0, w - band - (lo + num) - BORDER_RUN_IN)  # in mirrored columns
    crop = _sgbm(matcher, right[:, ::-1][:, c0:].copy(), left[:, ::-1][:, c0:].copy(), lo, num, pad)[:, ::-1]
    return np.ascontiguousarray(crop[:, :band]), band


def _left_right_consistent(raw_left: np.ndarray, raw_right: np.ndarray, lo: int,
                           max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """(left pixels whose match in the right view points back, |d_L(x) - d_R(x - d_L(x))| <= max_diff; left pixels
    whose match x - d_L(x) lies inside the right image), from 1/16 px maps."""
    h, w = raw_left.shape
    xr = np.arange(w, dtype=np.int32)[None, :] - ((raw_left.astype(np.int32) + 8) >> 4)
    inside = (xr >= 0) & (xr < w)
    rows = np.arange(h, dtype=np.int32)[:, None] * w
    dr = raw_right.ravel()[rows + np.clip(xr, 0, w - 1)].astype(np.int32)
    return inside & (dr >= lo * 16) & (np.abs(dr - raw_left) <= round(16 * max_diff)), inside


def _occluded_runs(disp: np.ndarray, step: float = 1.0) -> np.ndarray:
    """Holes whose scanline run has a nearer (larger) disparity on its right than on its left: occlusions.

    In the left view a surface hides the background just left of its left edge (Hirschmueller 2008
    tells occlusions from mismatches with the right view's map; this run rule needs only the left
    map and scored better on the tuning views). A run that starts at the image's left border counts too.
    """
    left_of = _nearest_valid(disp, 0, 1)
    right_of = _nearest_valid(disp, 0, -1)
    return np.isnan(disp) & ~(right_of - left_of <= step)


def _speckles(raw: np.ndarray, holes: np.ndarray, window: int, max_range: float) -> np.ndarray:
    """Pixels in small connected blobs of similar disparity (cv2.filterSpeckles on the 1/16 px map), as a mask."""
    hole, speck = np.int16(-32000), np.int16(-32001)
    marked = np.where(holes, hole, raw)
    cv2.filterSpeckles(marked, speck, window, round(max_range * 16))
    return marked == speck


def _nearest_valid(disp: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """For every pixel, the disparity of the nearest valid pixel walking from it against (dy, dx); NaN if none."""
    h, w = disp.shape
    if dy == 0:  # horizontal
        d = disp if dx > 0 else disp[:, ::-1]
        idx = np.where(np.isfinite(d), np.arange(w)[None, :], -1)
        np.maximum.accumulate(idx, axis=1, out=idx)
        v = np.take_along_axis(d, np.maximum(idx, 0), axis=1)
        v[idx < 0] = np.nan
        return v if dx > 0 else v[:, ::-1]
    if dx == 0:
        return _nearest_valid(disp.T, 0, dy).T
    # diagonal: shear rows so the diagonal becomes a column, walk it, shear back
    d = disp if dx > 0 else disp[:, ::-1]
    d = d if dy > 0 else d[::-1]
    sheared = np.full((h, w + h), np.nan, np.float32)
    rows = np.arange(h)[:, None]
    cols = np.arange(w)[None, :] - rows + h  # constant along a down-right diagonal
    sheared[rows, cols] = d
    walked = _nearest_valid(sheared.T, 0, 1).T
    v = walked[rows, cols]
    v = v if dy > 0 else v[::-1]
    return v if dx > 0 else v[:, ::-1]


_DIRECTIONS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _nearest_valid_source(valid: np.ndarray, dy: int, dx: int, py: np.ndarray, px: np.ndarray):
    """(flat index, distance) of the nearest valid pixel seen from (py, px) walking against (dy, dx), in one of the
    4 axis directions; index -1 where there is none."""
    h, w = valid.shape
    if dy == 0:
        v = valid if dx > 0 else valid[:, ::-1]
        idx = np.where(v, np.arange(w, dtype=np.int32)[None, :], np.int32(-1))
        np.maximum.accumulate(idx, axis=1, out=idx)
        col = idx[py, px] if dx > 0 else idx[py, w - 1 - px]
        found = col >= 0
        dist = (px - col) if dx > 0 else (w - 1 - px - col)
        col = col if dx > 0 else w - 1 - col
        return np.where(found, py * w + col, -1), dist
    v = valid if dy > 0 else valid[::-1]
    idx = np.where(v, np.arange(h, dtype=np.int32)[:, None], np.int32(-1))
    np.maximum.accumulate(idx, axis=0, out=idx)
    row = idx[py, px] if dy > 0 else idx[h - 1 - py, px]
    found = row >= 0
    dist = (py - row) if dy > 0 else (h - 1 - py - row)
    row = row if dy > 0 else h - 1 - row
    return np.where(found, row * w + px, -1), dist


def fill_holes_guided(checked: np.ndarray, guide: np.ndarray, alpha: float = 0.3, beta: float = 4.0) -> np.ndarray:
    """Fill each NaN pixel from the nearest valid pixel in one of 4 directions: the one most like it in colour.

    Score = mean absolute colour difference (grey levels) + alpha * distance (px), plus, in occluded
    runs (see _occluded_runs), beta * (candidate disparity - lowest candidate): Hirschmueller's
    background-favouring rule, softened. A hole beside a depth edge thus takes the disparity of the
    surface whose colour it shares; on the tuning views this beat Hirschmueller's 8-direction
    rule (fill_holes) and a plain background fill. ``guide``: the left image, gray or colour.
    """
    todo = ~np.isfinite(checked)
    if not todo.any() or todo.all():
        return checked.copy()
    w = checked.shape[1]
    flat_g = guide.reshape(checked.size, -1)
    flat_d = checked.ravel()
    py, px = np.nonzero(todo)
    py, px = py.astype(np.int32), px.astype(np.int32)
    where = py * w + px
    valid = ~todo
    found = _in_threads(lambda d: _nearest_valid_source(valid, *d, py, px), _DIRECTIONS[:4])
    src = np.stack([f[0] for f in found])
    dist = np.stack([f[1] for f in found]).astype(np.float32)
    ok = src >= 0
    s0 = np.maximum(src, 0)
    d = np.where(ok, flat_d[s0], np.inf)
    colour = flat_g[s0].astype(np.int16)
    colour -= flat_g[where].astype(np.int16)[None]
    np.abs(colour, out=colour)
    channels = colour.shape[2]  # their mean, summed channel by channel: numpy's mean over a short axis is slow
    score = sum(colour[..., c] for c in range(channels)) / np.float32(channels) + np.float32(alpha) * dist
    if beta > 0:  # occluded runs (_occluded_runs): a nearer surface on the right, or an open end
        with np.errstate(invalid="ignore"):  # inf - inf where a direction found nothing; masked by ok
            occluded = ~(ok[0] & ok[1] & (d[1] - d[0] <= 1.0))
            above = d - d.min(axis=0)[None]
        score += np.where(occluded[None] & ok, np.float32(beta) * above, np.float32(0))
    score[~ok] = np.inf
    best = np.argmin(score, axis=0)
    out = checked.copy()
    out.ravel()[where] = d[best, np.arange(where.size)]
    return out


def _in_threads(f, items) -> list:
    """[f(x) for x in items], on as many threads as OpenCV may use (numpy's scans and gathers release the GIL);
    in a pool worker, where OpenCV has one thread because the pool is the parallelism, in this one."""
    n = min(len(items), cv2.getNumThreads())
    if n <= 1:
        return [f(x) for x in items]
    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(f, items))


def fill_holes(checked: np.ndarray, directions: int = 8) -> np.ndarray:
    """Fill NaN pixels after Hirschmueller 2008: in occluded runs (_occluded_runs) the second lowest of the
    nearest valid disparities found in the 8 (or 4) directions, elsewhere their median."""
    todo = ~np.isfinite(checked)
    if not todo.any() or todo.all():
        return checked.copy()
    c = np.stack([_nearest_valid(checked, dy, dx)[todo] for dy, dx in _DIRECTIONS[:directions]])
    c.sort(axis=0)  # NaN last
    n = np.isfinite(c).sum(axis=0)
    cols = np.arange(c.shape[1])
    second_lowest = c[np.minimum(1, np.maximum(n - 1, 0)), cols]
    median = c[np.maximum(n - 1, 0) // 2, cols]
    occ = _occluded_runs(checked)[todo]
    out = checked.copy()
    out[todo] = np.where(occ, second_lowest, median)
    return out


def _edge_filter(disp: np.ndarray, holes: np.ndarray, guide: np.ndarray, s: DisparitySettings) -> np.ndarray:
    """The 5x5 median on filled pixels and their rim, or the guided weighted median ("wmf") everywhere."""
    if not np.isfinite(disp).any():
        return disp
    src = np.nan_to_num(disp, nan=0.0).astype(np.float32)
    if s.edge_filter == "wmf":  # also mends matched pixels: applied to the whole map
        where = np.ones(disp.shape, bool)
        filtered = cv2.ximgproc.weightedMedianFilter(guide, src, s.wmf_radius, s.wmf_sigma)
    else:
        where = cv2.dilate(holes.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        filtered = cv2.medianBlur(src, 5)
    where &= np.isfinite(disp)
    out = disp.copy()
    out[where] = filtered[where]
    return out


# ---------------------------------------------------------------- files and the command line

def write_pfm(path, disp: np.ndarray) -> None:
    """Little-endian single-channel PFM ("Pf", scale -1), rows bottom to top as the format says; NaN kept.
    `path` is a file name or a binary file open for writing."""
    disp = np.asarray(disp, dtype="<f4")
    h, w = disp.shape
    with contextlib.nullcontext(path) if hasattr(path, "write") else open(path, "wb") as f:
        f.write(f"Pf\n{w} {h}\n-1.0\n".encode("ascii"))
        f.write(np.ascontiguousarray(disp[::-1]).tobytes())


def read_pfm(path: str | Path) -> np.ndarray:
    """A PFM file (gray "Pf" or colour "PF", either byte order) as float32, rows top to bottom."""
    data = Path(path).read_bytes()
    parts, pos = [], 0
    while len(parts) < 4:  # magic, width, height, scale: whitespace separated
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise DisparityFileError(f"{path}: not a PFM file (truncated header)")
        parts.append(data[pos:end].decode("ascii", "replace"))
        pos = end
    pos += 1  # the single whitespace after the scale
    magic, w, h, scale = parts
    if magic not in ("Pf", "PF"):
        raise DisparityFileError(f"{path}: not a PFM file (magic {magic!r})")
    try:
        w, h, scale = int(w), int(h), float(scale)
    except ValueError:
        raise DisparityFileError(f"{path}: not a PFM file (bad size or scale)") from None
    channels = 3 if magic == "PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    n = w * h * channels
    if len(data) - pos < 4 * n:
        raise DisparityFileError(f"{path}: PFM data truncated ({len(data) - pos} bytes for {w}x{h}x{channels})")
    img = np.frombuffer(data, dtype, count=n, offset=pos).astype(np.float32)
    img = img.reshape((h, w, channels) if channels == 3 else (h, w))
    return img[::-1].copy()


def read_image(path: str | Path) -> np.ndarray:
    """An 8-bit image file as uint8 gray or BGR; one-line error if it is not one."""
    p = Path(path)
    if not p.is_file():
        raise DisparityFileError(f"{p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DisparityFileError(f"{p}: not an image OpenCV can read")
    if img.dtype != np.uint8:
        raise DisparityFileError(f"{p}: {img.dtype} pixels; 8-bit images only")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


LOW_MATCH_FRACTION = 0.3  # below this the "pair" is probably not one (swapped, unrectified, wrong range)
LOW_AGREEMENT = 0.7  # right_view_agreement below this, likewise: 0.87-0.95 on Middlebury and the synthetic pairs
# of the tests, 0.26-0.54 with left and right swapped


def main(args) -> int:
    """``phenorig disparity LEFT RIGHT --out DISP.pfm|.npy``."""
    out = Path(args.out)
    if out.suffix.lower() not in (".pfm", ".npy"):
        raise DisparityFileError(f"{out}: the output must end in .pfm or .npy")
    inputs, force = (args.left, args.right), getattr(args, "force", False)
    check_output(args.out, inputs=inputs, force=force)  # before the matching, which takes seconds
    left, right = read_image(args.left), read_image(args.right)
    if left.shape[:2] != right.shape[:2]:
        raise ImageSizeError(f"{args.left} is {left.shape[1]}x{left.shape[0]} but {args.right} is "
                             f"{right.shape[1]}x{right.shape[0]}: a rectified pair must have one size")
    if (left.ndim == 3) != (right.ndim == 3):
        left, right = (cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) if i.ndim == 3 else i for i in (left, right))
    h, w = left.shape[:2]
    num = args.num_disparities if args.num_disparities is not None else max(16, int(np.ceil(w / 4 / 16.0)) * 16)
    if num <= 0 or num % 16:
        raise UserError(f"--num-disparities must be a positive multiple of 16, not {num}")
    if args.min_disparity < 0 or args.min_disparity + num >= w:
        raise UserError(f"disparities {args.min_disparity}..{args.min_disparity + num - 1} do not fit an image {w} px wide")
    settings = DisparitySettings(min_disparity=args.min_disparity, num_disparities=num, fill=not args.no_fill,
                                 edge_filter=getattr(args, "edge_filter", "median"),
                                 lr_check=getattr(args, "lr_check", "internal"))
    t0 = time.perf_counter()
    res = compute_disparity_details(left, right, settings)
    seconds = time.perf_counter() - t0
    disp, matched = res.disparity, float(np.isfinite(res.checked).mean())
    try:
        with atomic_write(out, inputs=inputs, force=force) as f:
            write_pfm(f, disp) if out.suffix.lower() == ".pfm" else np.save(f, disp)
    except OSError as e:
        raise DisparityFileError(f"{out}: cannot write ({e.strerror})") from None
    valid = float(np.isfinite(disp).mean())
    lo, n = res.searched
    print(f"wrote {out}: {w}x{h} float32 disparity, {100 * valid:.1f} % of pixels valid, "
          f"range {args.min_disparity}..{args.min_disparity + num - 1} px (searched {lo}..{lo + n - 1}, the "
          f"scene's), {seconds:.2f} s", file=sys.stdout)
    if matched < LOW_MATCH_FRACTION or res.right_view_agreement < LOW_AGREEMENT:
        passed, what = ((matched, "pixels") if matched < LOW_MATCH_FRACTION else
                        (res.right_view_agreement, "pixels checked against the right view"))
        print(f"phenorig disparity: warning: only {100 * passed:.0f} % of {what} passed the left-right check; "
              "is it a rectified pair, left image first, with its disparities inside the range?", file=sys.stderr)
    return 0


__all__ = ["DisparityResult", "DisparitySettings", "compute_disparity", "compute_disparity_details", "fill_holes",
           "fill_holes_guided", "main", "read_image", "read_pfm", "scene_range", "write_pfm"]
