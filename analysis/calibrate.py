"""`phenorig calibrate`: a stereo calibration from chessboard pairs, in a log or in two image folders.

The method is Zhang's as papers 000 and 004 used it (through Matlab's / Bouguet's toolboxes), in
OpenCV: inner corners found in each image (cv2.findChessboardCornersSB, then cv2.cornerSubPix with
a window sized to the squares: on the simulator's views that halves the SB detector's own corner
error; the classic cv2.findChessboardCorners gives the same corners after cornerSubPix but can take
tens of seconds to give up on an image without the board, SB under half a second), each camera
calibrated on its own (cv2.calibrateCamera), then both refined together with the rotation and
translation between them (cv2.stereoCalibrate). The distortion model is Bouguet's default:
k1, k2, p1, p2 estimated, k3 fixed at 0 (ten views do not pin down a sixth-order term).

A pair is used only when both images show the whole board; fewer than 3 such pairs is an error.
``--board`` counts inner corners, OpenCV's convention: paper 004's "9x6" board of 25.4 mm squares is
``--board 9x6 --square 0.0254`` if its 9x6 are inner corners (``8x5`` if they are squares).
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from protocol.calibration import CameraIntrinsics, StereoCalibration
from protocol.errors import UserError
from protocol.outpath import atomic_write, check_output

MIN_PAIRS = 3
_TERM = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-7)


class CalibrationInputError(UserError, ValueError):
    """Calibration images or options that cannot give a calibration; the message says which and why."""


@dataclass(frozen=True)
class Board:
    cols: int  # inner corners along a row
    rows: int
    square_m: float

    @classmethod
    def parse(cls, text: str, square_m: float) -> "Board":
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
        if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
            raise CalibrationInputError(f"--board '{text}': expected inner corners COLSxROWS, e.g. 9x6")
        if not (square_m > 0 and np.isfinite(square_m)):
            raise CalibrationInputError(f"--square {square_m}: the square side must be a positive length in metres")
        return cls(int(m.group(1)), int(m.group(2)), float(square_m))

    @property
    def pattern(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    @property
    def object_points(self) -> np.ndarray:
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return (np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * self.square_m).astype(np.float32)


@dataclass
class CalibrationResult:
    calibration: StereoCalibration
    rms_px: float  # stereo RMS reprojection error over both cameras' corners
    rms_left_px: float  # each camera calibrated alone
    rms_right_px: float
    used: list[str] = field(default_factory=list)
    rejected: dict[str, str] = field(default_factory=dict)  # pair name -> why
    per_view_rms_px: list[float] = field(default_factory=list)


def find_corners(gray: np.ndarray, board: Board) -> np.ndarray | None:
    """(N, 1, 2) float32 sub-pixel inner corners in OpenCV's order, or None if the whole board is not seen."""
    ok, corners = cv2.findChessboardCornersSB(gray, board.pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    grid = corners.reshape(board.rows, board.cols, 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=k), axis=2).min() for k in (0, 1))
    half = int(np.clip(round(0.4 * spacing), 2, 12))  # the window spans most of a square, never a neighbour corner
    return cv2.cornerSubPix(gray, corners.astype(np.float32), (half, half), (-1, -1), _TERM)


def _same_order(left: np.ndarray, right: np.ndarray, board: Board) -> np.ndarray:
    """The right corners in the left's order: a detector may start either image at another corner.

    Between the two views each corner moves by its disparity, which varies smoothly and much less
    than the board's size, so of the grid's four orderings (as found, reversed, rows or columns
    flipped) the right one is the one whose corner displacements vary least.
    """
    l = left.reshape(board.rows, board.cols, 2)
    r = right.reshape(board.rows, board.cols, 2)
    candidates = [r, r[::-1, ::-1], r[::-1, :], r[:, ::-1]]
    best = int(np.argmin([(c - l).reshape(-1, 2).var(axis=0).sum() for c in candidates]))
    return np.ascontiguousarray(candidates[best]).reshape(right.shape)


def _gray(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def calibrate_pairs(pairs: Iterable[tuple[str, np.ndarray, np.ndarray]], board: Board, source: str = "input",
                    progress=None) -> CalibrationResult:
    """Calibrate from (name, left RGB, right RGB) pairs; errors name `source`."""
    obj, img_l, img_r, used, rejected = [], [], [], [], {}
    size = None
    total = 0
    for name, left, right in pairs:
        total += 1
        for side, img in (("left", left), ("right", right)):
            s = (img.shape[1], img.shape[0])
            if size is None:
                size, first = s, f"{name} ({side})"
            elif s != size:
                raise CalibrationInputError(f"{name} ({side}): image is {s[0]}x{s[1]} but {first} is "
                                            f"{size[0]}x{size[1]}; all calibration images must share one size")
        cl, cr = find_corners(_gray(left), board), find_corners(_gray(right), board)
        if cl is None or cr is None:
            missing = " and ".join(s for s, c in (("left", cl), ("right", cr)) if c is None)
            rejected[name] = f"no whole {board.cols}x{board.rows} board in the {missing} image"
        else:
            obj.append(board.object_points)
            img_l.append(cl)
            img_r.append(_same_order(cl, cr, board))
            used.append(name)
        if progress is not None:
            progress(name, name in used, rejected.get(name))
    if total == 0:
        raise CalibrationInputError(f"{source}: no stereo pairs to calibrate from")
    if len(used) < MIN_PAIRS:
        raise CalibrationInputError(
            f"{source}: only {len(used)} of {total} pairs show the whole {board.cols}x{board.rows} board (inner "
            f"corners) in both images, at least {MIN_PAIRS} needed; check --board and the images")
    flags = cv2.CALIB_FIX_K3
    rms_l, K1, D1, _, _ = cv2.calibrateCamera(obj, img_l, size, None, None, flags=flags, criteria=_TERM)
    rms_r, K2, D2, _, _ = cv2.calibrateCamera(obj, img_r, size, None, None, flags=flags, criteria=_TERM)
    rms, K1, D1, K2, D2, R, T, _, _, _, _, per_view = cv2.stereoCalibrateExtended(
        obj, img_l, img_r, K1, D1, K2, D2, size, None, None,
        flags=cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3, criteria=_TERM)
    if not np.isfinite(rms):
        raise CalibrationInputError(f"{source}: the stereo calibration did not converge; use more varied board poses")
    D1, D2 = (np.asarray(D, float).ravel()[:5] for D in (D1, D2))
    calib = StereoCalibration(size, CameraIntrinsics(np.asarray(K1, float), D1),
                              CameraIntrinsics(np.asarray(K2, float), D2),
                              np.asarray(R, float), np.asarray(T, float).ravel(),
                              extra={"chessboard_calibration": {
                                  "board_inner_corners": [board.cols, board.rows], "square_m": board.square_m,
                                  "pairs_used": len(used), "pairs_rejected": len(rejected),
                                  "rms_reprojection_px": float(rms),
                                  "rms_left_px": float(rms_l), "rms_right_px": float(rms_r),
                                  "method": "opencv findChessboardCornersSB+cornerSubPix, calibrateCamera, "
                                            "stereoCalibrate (k3 fixed)"}})
    per_view_rms = np.sqrt(np.mean(np.asarray(per_view, float) ** 2, axis=1)).tolist()
    return CalibrationResult(calib, float(rms), float(rms_l), float(rms_r), used, rejected, per_view_rms)


def folder_pairs(left: list[str], right: list[str]) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    from analysis.importer import paired_files, read_image

    for lp, rp in paired_files(left, right):
        yield f"{lp.name}|{rp.name}", read_image(lp), read_image(rp)


def log_pairs(path: str) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    from analysis.logread import LogReader

    for p in LogReader(path).pairs():
        yield f"pair {p.sequence}", p.left, p.right


def _kept_from_log(path: str) -> tuple[np.ndarray | None, float | None]:
    """The mounting (world_from_left, camera height) of the log's own calibration, which a board cannot tell."""
    from analysis.logread import LogError, LogReader

    try:
        c = LogReader(path).info().calibration
    except LogError:
        return None, None
    return c.world_from_left, c.camera_height_m


def main(args) -> int:
    """`phenorig calibrate [LOG] [--left DIR --right DIR] --board 9x6 --square 0.0254 --out CALIB.json`."""
    t0 = time.monotonic()
    board = Board.parse(args.board, args.square)
    if args.log and (args.left or args.right):
        raise CalibrationInputError("give either a LOG or --left and --right folders, not both")
    out, force = Path(args.out), getattr(args, "force", False)
    if args.log:
        inputs = [args.log]
        check_output(args.out, inputs=inputs, force=force)
        source, pairs = args.log, log_pairs(args.log)
    elif args.left and args.right:
        from analysis.importer import paired_files

        inputs = [p for pair in paired_files([args.left], [args.right]) for p in pair]
        check_output(args.out, inputs=inputs, force=force)
        source, pairs = f"{args.left} / {args.right}", folder_pairs([args.left], [args.right])
    else:
        raise CalibrationInputError("give a LOG with chessboard pairs, or both --left and --right image folders")

    def progress(name, ok, why):
        print(f"  {name}: {'board found in both' if ok else why}", flush=True)

    r = calibrate_pairs(pairs, board, source, progress)
    calib = r.calibration
    kept = ""
    if args.log:
        wfl, height = _kept_from_log(args.log)
        if wfl is not None or height is not None:
            calib = StereoCalibration(calib.image_size, calib.left, calib.right, calib.R, calib.T, wfl, height,
                                      calib.extra)
            kept = " (world_from_left / camera_height_m kept from the log's calibration)"
    with atomic_write(out, "w", inputs=inputs, force=force) as f:
        f.write(calib.to_json() + "\n")
    n = len(r.used) + len(r.rejected)
    print(f"pairs: {len(r.used)} of {n} used" + (f", {len(r.rejected)} rejected" if r.rejected else ""))
    for side, cam, rms1 in (("left", calib.left, r.rms_left_px), ("right", calib.right, r.rms_right_px)):
        K = cam.K
        print(f"{side:>5}: fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px, "
              f"D {np.array2string(cam.D, precision=4, separator=' ')}, RMS alone {rms1:.3f} px")
    worst = int(np.argmax(r.per_view_rms_px))
    print(f"stereo: RMS reprojection error {r.rms_px:.3f} px (worst: {r.used[worst]}, "
          f"{r.per_view_rms_px[worst]:.3f} px), baseline {calib.baseline_m * 1000:.2f} mm")
    print(f"wrote {out}{kept}, {time.monotonic() - t0:.1f} s")
    return 0
