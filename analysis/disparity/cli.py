"""``phenorig disparity LEFT RIGHT --out DISP.pfm|.npy``: the refined matcher on two image files."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

from protocol.errors import UserError
from protocol.outpath import atomic_write, check_output

from ..stereo import ImageSizeError
from .files import DisparityFileError, read_image, write_pfm
from .match import LOW_AGREEMENT, LOW_MATCH_FRACTION, compute_disparity_details
from .settings import DisparitySettings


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
