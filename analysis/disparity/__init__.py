"""The refined disparity matcher: SGBM plus the checks and fills that make its map dense and right.

``compute_disparity(left, right, settings)`` is the one call the rest of the
project makes: every analysis and the live view match through it, each with
its own settings (``method="bare"``, ``bare_settings()``, is the single SGBM
call, for the live view's preview). Inputs: a *rectified* pair, uint8, gray (HxW) or colour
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
   no right pixel to look at (a crop about a seventh of a pass wide at 1280 px);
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
   structures survive);
8. a colour-weighted median at the disparity edges only (``edge_median``:
   pixels whose 3x3 neighbourhood spans more than 1.5 px, 21 samples within
   4 px weighted by grey-level likeness): SGBM's errors that pass its checks
   are mostly a surface fattened over its neighbour at a depth edge.

Option ``edge_filter="wmf"``: instead of 7 and 8, an edge-aware weighted median
(cv2.ximgproc.weightedMedianFilter, radius 4, guided by the left image) over
the *whole* map, which also mends matched pixels: better on all four
Middlebury scenes but several times slower at 1280x1024 (bench_stereo), so it is
not the default. The colour-guided fill (6) and the edge median (8) keep the
default edge-aware.

``phenorig disparity LEFT RIGHT --out DISP.pfm`` runs it on two image files;
``read_pfm``/``write_pfm`` keep NaN and follow the PFM spec (rows bottom to top).
"""

from .files import DisparityFileError, read_image, read_pfm, write_pfm
from .fill import fill_holes, fill_holes_guided
from .match import (
           LOW_MATCH_FRACTION,
           DisparityResult,
           compute_disparity,
           compute_disparity_details,
           scene_range,
)
from .settings import DisparitySettings, bare_settings, settings_for_depths

__all__ = ["LOW_MATCH_FRACTION", "DisparityFileError", "DisparityResult", "DisparitySettings", "bare_settings", "compute_disparity",
           "compute_disparity_details", "fill_holes", "fill_holes_guided", "read_image", "read_pfm", "scene_range",
           "settings_for_depths", "write_pfm"]
