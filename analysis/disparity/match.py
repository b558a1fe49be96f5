"""The matching itself: range finding, SGBM of both views, the left-right check and the speckle filter."""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..stereo import ImageSizeError, SgbmParams, sgbm_disparity
from .fill import edge_filter, edge_median, fill_holes, fill_holes_guided
from .settings import MODES, DisparitySettings

LOW_MATCH_FRACTION = 0.3  # below this the "pair" is probably not one (swapped, unrectified, wrong range)
LOW_AGREEMENT = 0.7  # right_view_agreement below this, likewise: 0.87-0.95 on Middlebury and the synthetic pairs
# of the tests, 0.26-0.54 with left and right swapped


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
    if s.method == "bare":
        return _bare(left, right, s, lo, num, (full_h, full_w), seconds, searched)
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
            out = edge_filter(out, holes, guide, s.edge_filter, s.wmf_radius, s.wmf_sigma)
            t = _tick(seconds, "edge_filter", t)
        if s.edge_filter == "median" and s.edge_median_px > 0:
            out = edge_median(out, guide, s.edge_median_px, s.edge_median_radius, s.edge_median_step,
                              s.edge_median_sigma)
            t = _tick(seconds, "edge_median", t)
    if s.binning == 2:
        out, checked = _unbin2(out, full_h, full_w), _unbin2(checked, full_h, full_w)
        holes = ~np.isfinite(checked)
        _tick(seconds, "unbin", t)
    return DisparityResult(out, checked, holes, seconds, searched, agreement)


def _bare(left, right, s: DisparitySettings, lo: int, num: int, full: tuple, seconds: dict, searched) -> DisparityResult:
    """The one SGBM call (``method="bare"``): its own left-right check and speckle filter, nothing after."""
    t = time.perf_counter()
    p = SgbmParams(lo, num, s.block_size, s.uniqueness, s.speckle_window, int(round(s.speckle_range)),
                   max(1, round(s.lr_max_diff)), MODES[s.mode], s.p1, s.p2)
    disp = sgbm_disparity(left, right, p)
    t = _tick(seconds, "sgbm", t)
    if s.binning == 2:
        disp = _unbin2(disp, *full)
        _tick(seconds, "unbin", t)
    return DisparityResult(disp, disp, ~np.isfinite(disp), seconds, searched)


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
        uniquenessRatio=s.uniqueness, speckleWindowSize=0, speckleRange=0, mode=MODES[s.mode])


_RIGHT_PAD = 8


def _sgbm(matcher, left: np.ndarray, right: np.ndarray, lo: int, num: int, pad: bool, run_in: bool = False) -> np.ndarray:
    """SGBM disparity in 1/16 px (int16; below lo * 16 = invalid); with ``pad`` the left border is matched too, or,
    with ``run_in`` as well, the left border is only run-in for the columns after it and is not padded."""
    p = lo + num if pad and not run_in else 0
    q = _RIGHT_PAD if pad else 0  # SGBM's last columns come out wrong (disparity 0): match a few spare ones
    w = left.shape[1]
    if p or q:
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
    pair is matched over a crop that covers them, about a seventh of a second pass at 1280 px.
    """
    if not pad:
        return None, 0
    w = left.shape[1]
    band = min(w, lo + num)
    c0 = max(0, w - band - (lo + num) - BORDER_RUN_IN)  # in mirrored columns
    crop = _sgbm(matcher, right[:, ::-1][:, c0:].copy(), left[:, ::-1][:, c0:].copy(), lo, num, pad,
                 run_in=c0 > 0)[:, ::-1]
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


def _speckles(raw: np.ndarray, holes: np.ndarray, window: int, max_range: float) -> np.ndarray:
    """Pixels in small connected blobs of similar disparity (cv2.filterSpeckles on the 1/16 px map), as a mask."""
    hole, speck = np.int16(-32000), np.int16(-32001)
    marked = np.where(holes, hole, raw)
    cv2.filterSpeckles(marked, speck, window, round(max_range * 16))
    return marked == speck
