"""Hole filling and edge filtering of a checked disparity map (NaN = no disparity)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

PARALLEL_PIXELS = 20000  # edge_median splits a larger edge set between two threads
NO_GREY = 511  # edge_median's grey level of a pixel without disparity (weight 0)


def _occluded_runs(disp: np.ndarray, step: float = 1.0) -> np.ndarray:
    """Holes whose scanline run has a nearer (larger) disparity on its right than on its left: occlusions.

    In the left view a surface hides the background just left of its left edge (Hirschmueller 2008
    tells occlusions from mismatches with the right view's map; this run rule needs only the left
    map and scored better on the tuning views). A run that starts at the image's left border counts too.
    """
    left_of = _nearest_valid(disp, 0, 1)
    right_of = _nearest_valid(disp, 0, -1)
    return np.isnan(disp) & ~(right_of - left_of <= step)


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


def _run_ends(holes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every hole in row-major order (np.nonzero's), the column of the valid pixel just before its run of
    holes along the row and just after it; -1 where the run reaches the image's edge. One pass over the rows'
    run boundaries instead of a running maximum over the whole image per direction."""
    h, w = holes.shape
    m = np.zeros((h, w + 2), np.int8)  # a valid column each side, so no run spans two rows
    m[:, 1:-1] = holes
    step = np.diff(m.ravel())
    before = np.flatnonzero(step == 1)  # the valid pixel before each run (padded flat index)
    last = np.flatnonzero(step == -1)  # each run's last hole
    length = last - before
    before_col = before % (w + 2) - 1  # -1: the padding, no valid pixel
    after_col = (last + 1) % (w + 2) - 1
    after_col[after_col == w] = -1
    return np.repeat(before_col, length).astype(np.int32), np.repeat(after_col, length).astype(np.int32)


def _nearest_valid_sources(holes: np.ndarray, py: np.ndarray, px: np.ndarray):
    """(flat index, distance) of the nearest valid pixel of each hole (py, px: np.nonzero(holes)) on its left, its
    right, above and below, as 4 x N arrays; index -1 where there is none."""
    h, w = holes.shape
    left, right = _run_ends(holes)
    holes_t = cv2.transpose(holes.view(np.uint8)).view(bool)  # columns as rows; its holes in column-major order
    up_t, down_t = _run_ends(holes_t)
    dtype = np.int16 if h < 2 ** 15 else np.int32
    back = np.empty((w, h), dtype)
    rows = []
    for col_t in (up_t, down_t):  # back to row-major order
        back[holes_t] = col_t
        rows.append(cv2.transpose(back)[holes].astype(np.int32))
    up, down = rows
    src = np.stack([np.where(left >= 0, py * w + left, -1), np.where(right >= 0, py * w + right, -1),
                    np.where(up >= 0, up * w + px, -1), np.where(down >= 0, down * w + px, -1)])
    dist = np.stack([px - left, right - px, py - up, down - py])
    return src, dist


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
    src, dist = _nearest_valid_sources(todo, py, px)
    dist = dist.astype(np.float32)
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


def edge_filter(disp: np.ndarray, holes: np.ndarray, guide: np.ndarray, kind: str = "median", wmf_radius: int = 4,
                wmf_sigma: float = 25.0) -> np.ndarray:
    """``kind`` "median": a 5x5 median on the filled pixels (``holes``) and their rim; "wmf": the weighted median
    guided by ``guide`` everywhere."""
    if not np.isfinite(disp).any():
        return disp
    src = np.nan_to_num(disp, nan=0.0).astype(np.float32)
    if kind == "wmf":  # also mends matched pixels: applied to the whole map
        where = np.ones(disp.shape, bool)
        filtered = cv2.ximgproc.weightedMedianFilter(guide, src, wmf_radius, wmf_sigma)
    else:
        where = cv2.dilate(holes.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        filtered = cv2.medianBlur(src, 5)
    where &= np.isfinite(disp)
    out = disp.copy()
    out[where] = filtered[where]
    return out


def edge_median(disp: np.ndarray, guide: np.ndarray, edge_px: float = 1.5, radius: int = 4, step: int = 2,
                sigma: float = 12.0) -> np.ndarray:
    """A colour-weighted median at the disparity edges only: pixels whose 3x3 neighbourhood spans more than
    ``edge_px`` take the weighted median of the disparities sampled every ``step`` px within ``radius``
    (a square grid without its corners),
    each weighted by exp(-|grey difference| / ``sigma``) to the pixel.

    SGBM's errors that survive its checks sit at depth edges (a foreground surface fattened over the
    background beside it); a median there guided by colour puts each side back on its own surface. The
    whole-map weighted median does this too but costs several SGBM calls; the edges are a tenth of a
    typical map. Sorting packed (disparity, weight) keys row by row keeps it in numpy."""
    finite = np.isfinite(disp)
    src = np.where(finite, disp, np.float32(0))
    k = np.ones((3, 3), np.uint8)
    span = cv2.dilate(src, k) - cv2.erode(src, k)
    flat = np.flatnonzero((span > edge_px) & finite)
    if not len(flat):
        return disp
    g = guide if guide.ndim == 2 else cv2.cvtColor(guide, cv2.COLOR_BGR2GRAY)
    h, w = disp.shape
    r = radius
    W = w + 2 * r
    # one int32 per pixel: (disparity - base) in 1/16 px above 9 bits of grey level (NO_GREY: no disparity)
    base = float(src[finite].min())
    d16 = np.clip(np.rint((src - base) * 16), 0, 2 ** 21).astype(np.int32)
    packed = (d16 << 9) | np.where(finite, g, NO_GREY).astype(np.int32)
    packed = cv2.copyMakeBorder(packed, r, r, r, r, cv2.BORDER_REPLICATE).ravel()
    lut = np.zeros(2 * NO_GREY + 1, np.int32)  # |grey difference| -> integer weight 1..255; 0 from no disparity
    lut[:256] = np.rint(np.exp(-np.arange(256) / sigma) * 254).astype(np.int32) + 1
    offsets = [dy * W + dx for dy in range(-r, r + 1, step) for dx in range(-r, r + 1, step)
               if abs(dy) < r or abs(dx) < r]  # the grid's corners off: as good on the tuning views, cheaper

    def medians(centre: np.ndarray) -> np.ndarray:
        gc = packed[centre] & NO_GREY
        rows = np.empty((len(offsets), len(centre)), np.int32)  # per sample: disparity << 9 | weight
        for i, o in enumerate(offsets):
            v = packed[centre + o]
            grey = v & NO_GREY
            rows[i] = (v ^ grey) | lut[np.abs(grey - gc)]
        keys = cv2.transpose(rows)
        keys.sort(axis=1)
        cum = np.cumsum(keys & NO_GREY, axis=1, dtype=np.int32)
        pick = np.argmax(cum * 2 >= cum[:, -1:], axis=1)
        return (keys[np.arange(len(centre)), pick] >> 9).astype(np.float32) * np.float32(1 / 16) + np.float32(base)

    centre = (flat // w + r) * W + flat % w + r
    out = disp.copy()
    if len(flat) < PARALLEL_PIXELS:
        out.ravel()[flat] = medians(centre)
        return out
    with ThreadPoolExecutor(2) as pool:  # numpy's gathers and sorts release the GIL: both cores, half the time
        halves = np.array_split(centre, 2)
        for part, values in zip(np.array_split(flat, 2), pool.map(medians, halves)):
            out.ravel()[part] = values
    return out
