"""Simulated chessboard views: a planar calibration board seen by the stereo head, with exact truth.

Why it is built this way:

- Geometry is exact per pixel: each pixel centre's ray is the rig's own OpenCV-model ray
  (``SimStereoRig.rays``: lens distortion inverted to convergence), intersected with the board
  plane. A calibration that recovers the rig's K, D, R, T is therefore right, and one that does
  not is wrong, with no renderer approximation between them.
- Anti-aliasing: the sensor integrates light over each pixel's area, so each pixel averages
  ``supersample x supersample`` samples spread over its square. The board coordinates of the
  sub-samples come from the exact pixel-centre hit plus the local derivative of the
  pixel -> board map (central differences of neighbouring exact hits); the map is a homography
  composed with a smooth distortion, so over half a pixel the linear term is exact to ~1e-6 px
  (tests/test_calibrate.py checks it against undistorting the sub-sample positions directly).
  Only pixels whose footprint crosses an edge are sub-sampled (the same result as sub-sampling
  every pixel, which the tests check, at a fraction of the cost).
- Radiometry: albedo (black 0.05, white 0.85 on a white plate, a grey background) times a mild
  lighting gradient across the board, then the renderer's sensor model (shot noise with
  hil_sim.render.ELECTRONS_PER_DN and READ_NOISE_DN), an optional Gaussian lens blur, and 8-bit
  quantisation.

Board frame (OpenCV calibration convention): inner corner (i, j) is at (i * square, j * square, 0),
i = 0..cols-1 along x, j = 0..rows-1 along y; the squares extend one square beyond the inner
corners, the white plate ``margin`` squares further. ``pose`` is the 4x4 left_from_board transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hil_sim.optics import SimStereoRig

ELECTRONS_PER_DN = 40.0  # as hil_sim/render.py's sensor (not imported: that module needs Embree)
READ_NOISE_DN = 1.5
BLACK_ALBEDO = 0.05
WHITE_ALBEDO = 0.85
BACKGROUND_ALBEDO = 0.3
WHITE_DN = 215.0  # a white square under full light, before the gradient


@dataclass(frozen=True)
class Chessboard:
    """Inner corners cols x rows (OpenCV's patternSize), square side in metres, white margin in squares."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.0254
    margin_squares: float = 1.0

    @property
    def object_points(self) -> np.ndarray:
        """(cols*rows, 3) inner corners in the board frame, in OpenCV's row-major detection order."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * self.square_m

    @property
    def plate_corners(self) -> np.ndarray:
        """(4, 3) the outer corners of the white plate in the board frame."""
        m = (1.0 + self.margin_squares) * self.square_m
        x0, x1 = -m, (self.cols - 1) * self.square_m + m
        y0, y1 = -m, (self.rows - 1) * self.square_m + m
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.cols - 1) / 2, (self.rows - 1) / 2, 0.0]) * self.square_m

    @property
    def plate_width_m(self) -> float:
        return float(self.plate_corners[1, 0] - self.plate_corners[0, 0])

    def cell(self, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        """Which region board coordinates (metres) fall in: 0 background (or NaN, no hit), 1 the white
        margin, 2 + a * (rows + 1) + b the pattern square (a, b), a = 0..cols, b = 0..rows."""
        s = self.square_m
        with np.errstate(invalid="ignore"):
            a = np.floor(bx / s) + 1  # square column, 0..cols on the pattern
            b = np.floor(by / s) + 1
            on_pattern = (a >= 0) & (a <= self.cols) & (b >= 0) & (b <= self.rows)
            m = (1.0 + self.margin_squares) * s
            on_plate = ((bx >= -m) & (bx <= (self.cols - 1) * s + m)
                        & (by >= -m) & (by <= (self.rows - 1) * s + m))
        square = np.where(on_pattern, 2 + a * (self.rows + 1) + b, 0).astype(np.int64)
        return np.where(on_pattern, square, np.where(on_plate, 1, 0))

    def cell_albedo(self, cell: np.ndarray) -> np.ndarray:
        sq = cell - 2
        black = (cell >= 2) & ((sq // (self.rows + 1) + sq % (self.rows + 1)) % 2 == 0)
        return np.where(black, BLACK_ALBEDO, np.where(cell == 0, BACKGROUND_ALBEDO, WHITE_ALBEDO))

    def albedo(self, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        """Reflectance at board coordinates (metres); NaN coordinates (no hit) are background."""
        return self.cell_albedo(self.cell(bx, by))


@dataclass(frozen=True)
class ChessboardView:
    left: np.ndarray  # HxWx3 uint8 RGB
    right: np.ndarray
    pose: np.ndarray  # 4x4 left_from_board
    corners_left: np.ndarray  # (N, 2) true pixel positions of the inner corners
    corners_right: np.ndarray


def _board_coordinates(rig: SimStereoRig, cam: int, cam_from_board: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Board-frame x, y (H, W) where each pixel centre's ray meets the board plane (NaN: no hit)."""
    w, h = rig.image_size
    d = rig.rays(cam)  # (H*W, 3), z = 1, camera frame
    R, t = cam_from_board[:3, :3], cam_from_board[:3, 3]
    n = R[:, 2]
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (n @ t) / denom
    lam[~(lam > 0)] = np.nan  # behind the camera or parallel
    p = lam[:, None] * d - t  # camera-frame offset from the board origin
    bxy = p @ R[:, :2]  # = R^T p, first two components
    return bxy[:, 0].reshape(h, w), bxy[:, 1].reshape(h, w)


def pixel_albedo(rig: SimStereoRig, cam: int, board: Chessboard, cam_from_board: np.ndarray,
                 supersample: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W) reflectance averaged over each pixel's area, and the board coordinates of the pixel centres."""
    bx, by = _board_coordinates(rig, cam, cam_from_board)
    dxu, dxv = np.gradient(bx, axis=1), np.gradient(bx, axis=0)
    dyu, dyv = np.gradient(by, axis=1), np.gradient(by, axis=0)
    cell = board.cell(bx, by)
    albedo = board.cell_albedo(cell)
    # Only pixels whose footprint (a parallelogram in board coordinates) straddles an edge need the
    # sub-samples: the squares are convex, so a footprint whose four corners lie in one square lies
    # inside it (the plate's margin and the background are not convex, but a pixel whose four corners
    # are all in them holds at most a sliver of a plate corner). Neighbouring pixels share footprint
    # corners: one (H+1) x (W+1) grid of them, each a pixel's upper-left corner by the linear map.
    cx = np.pad(bx - 0.5 * (dxu + dxv), ((0, 1), (0, 1)), mode="edge")
    cy = np.pad(by - 0.5 * (dyu + dyv), ((0, 1), (0, 1)), mode="edge")
    cx[-1, :-1] += dxv[-1]  # the last row and column of corners lie a pixel below / right of the previous
    cy[-1, :-1] += dyv[-1]
    cx[:-1, -1] += dxu[:, -1]
    cy[:-1, -1] += dyu[:, -1]
    cx[-1, -1] += dxu[-1, -1] + dxv[-1, -1]
    cy[-1, -1] += dyu[-1, -1] + dyv[-1, -1]
    cc = board.cell(cx, cy)
    edge = (cc[:-1, :-1] != cell) | (cc[1:, :-1] != cell) | (cc[:-1, 1:] != cell) | (cc[1:, 1:] != cell)
    if supersample > 1 and edge.any():
        ex, ey = bx[edge], by[edge]
        exu, exv, eyu, eyv = dxu[edge], dxv[edge], dyu[edge], dyv[edge]
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        acc = np.zeros_like(ex)
        for dv in offsets:
            for du in offsets:
                acc += board.albedo(ex + exu * du + exv * dv, ey + eyu * du + eyv * dv)
        albedo[edge] = acc / supersample**2
    return albedo, bx, by


def render_camera(rig: SimStereoRig, cam: int, board: Chessboard, cam_from_board: np.ndarray,
                  rng: np.random.Generator, supersample: int = 4, light_gradient=(0.15, -0.1),
                  blur_sigma_px: float = 0.5) -> np.ndarray:
    """One camera's HxWx3 uint8 RGB view of the board (see the module docstring for the model)."""
    albedo, bx, by = pixel_albedo(rig, cam, board, cam_from_board, supersample)
    # A mild light gradient across the plate (a lamp off to one side), unity at the board centre;
    # the background, farther away, gets the plate's centre light.
    c = board.centre
    size = board.plate_width_m
    gx, gy = light_gradient
    with np.errstate(invalid="ignore"):
        on_plate = np.abs(albedo - BACKGROUND_ALBEDO) > 1e-9
    light = np.where(on_plate, 1.0 + gx * np.nan_to_num((bx - c[0]) / size) + gy * np.nan_to_num((by - c[1]) / size),
                     1.0)
    signal = WHITE_DN / WHITE_ALBEDO * albedo * np.clip(light, 0.5, 1.5)
    if blur_sigma_px > 0:
        signal = cv2.GaussianBlur(signal, (0, 0), blur_sigma_px)
    signal = np.repeat(signal[:, :, None], 3, axis=2)
    noise = rng.standard_normal(signal.shape) * np.sqrt(signal / ELECTRONS_PER_DN + READ_NOISE_DN**2)
    return np.clip(np.rint(signal + noise), 0, 255).astype(np.uint8)


def cam_from_board(rig: SimStereoRig, cam: int, left_from_board: np.ndarray) -> np.ndarray:
    if cam == 0:
        return left_from_board
    right_from_left = np.eye(4)
    right_from_left[:3, :3], right_from_left[:3, 3] = rig.R, rig.T
    return right_from_left @ left_from_board


def true_corners(rig: SimStereoRig, cam: int, board: Chessboard, left_from_board: np.ndarray) -> np.ndarray:
    """(N, 2) exact pixel positions of the inner corners in camera cam (OpenCV projection)."""
    T = cam_from_board(rig, cam, left_from_board)
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    uv, _ = cv2.projectPoints(board.object_points, rvec, T[:3, 3], rig.K[cam], rig.D[cam])
    return uv.reshape(-1, 2)


def render_view(rig: SimStereoRig, board: Chessboard, left_from_board: np.ndarray, noise_seed: int = 0,
                supersample: int = 4, light_gradient=(0.15, -0.1), blur_sigma_px: float = 0.5) -> ChessboardView:
    """The stereo pair of the board at pose left_from_board, with the true corner positions."""
    rng = np.random.default_rng(noise_seed)
    imgs = [render_camera(rig, cam, board, cam_from_board(rig, cam, left_from_board), rng, supersample,
                          light_gradient, blur_sigma_px) for cam in (0, 1)]
    return ChessboardView(imgs[0], imgs[1], left_from_board,
                          true_corners(rig, 0, board, left_from_board), true_corners(rig, 1, board, left_from_board))


def _rotation(axis, angle_rad: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(axis, float) * angle_rad)
    return R


def _fits(rig: SimStereoRig, board: Chessboard, left_from_board: np.ndarray, border_px: float) -> bool:
    """Both cameras see the whole plate, from its front, inside the image by border_px."""
    w, h = rig.image_size
    for cam in (0, 1):
        T = cam_from_board(rig, cam, left_from_board)
        pts = board.plate_corners @ T[:3, :3].T + T[:3, 3]
        if np.any(pts[:, 2] <= 0.05):
            return False
        centre = board.centre @ T[:3, :3].T + T[:3, 3]
        view = centre / np.linalg.norm(centre)
        if abs(float(view @ T[:3, 2])) < math.cos(math.radians(65)):  # too grazing to detect reliably
            return False
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        # sample the plate's outline densely: distortion bends its edges
        s = np.linspace(0, 1, 9)[:-1, None]
        c = board.plate_corners
        outline = np.vstack([c[k] + s * (c[(k + 1) % 4] - c[k]) for k in range(4)])
        uv, _ = cv2.projectPoints(outline, rvec, T[:3, 3], rig.K[cam], rig.D[cam])
        uv = uv.reshape(-1, 2)
        if (np.any(uv[:, 0] < border_px) or np.any(uv[:, 0] > w - 1 - border_px)
                or np.any(uv[:, 1] < border_px) or np.any(uv[:, 1] > h - 1 - border_px)):
            return False
    return True


def calibration_poses(rig: SimStereoRig, board: Chessboard, n: int = 10, seed: int = 0,
                      max_tilt_deg: float = 45.0, fill=(0.4, 0.7), max_roll_deg: float = 20.0) -> list[np.ndarray]:
    """n varied left_from_board poses as a careful operator would hold the board.

    The first view is nearly frontal (5 deg); the others' tilts spread over 15..max_tilt_deg (a
    golden-ratio sequence) about axes spread around the board normal, with a roll up to
    max_roll_deg; the board's
    image position is stratified over the field of view (a 3x3 grid, then random), its size in the
    image is a share `fill` of the image width, and both cameras see the whole plate. Deterministic
    for a seed; raises ValueError when the rig cannot see the board whole (board too big or too small).
    """
    rng = np.random.default_rng(seed)
    w, h = rig.image_size
    fx = rig.K[0][0, 0]
    border = 0.02 * w
    grid = [(gx, gy) for gy in (-1, 0, 1) for gx in (-1, 0, 1)]
    order = rng.permutation(len(grid))
    poses = []
    for k in range(n):
        tilt = math.radians(15.0 + (max_tilt_deg - 15.0) * ((k * 0.618034) % 1.0)) if k else math.radians(5.0)
        axis_angle = 2 * math.pi * ((k * 0.381966 + rng.uniform(-0.05, 0.05)) % 1.0)
        gx, gy = grid[order[k % len(grid)]] if k < len(grid) else rng.uniform(-1, 1, 2)
        for attempt in range(400):
            shrink = 1.0 - attempt / 400.0  # back off towards the image centre and a smaller board
            share = rng.uniform(*fill) * (0.6 + 0.4 * shrink)
            depth = fx * board.plate_width_m / (share * w)
            u = w / 2 + gx * shrink * 0.5 * (w * (1 - share)) + rng.normal(0, 0.02 * w)
            v = h / 2 + gy * shrink * 0.5 * (h - share * w * board.rows / board.cols) + rng.normal(0, 0.02 * h)
            ray = cv2.undistortPoints(np.array([[[u, v]]], float), rig.K[0], rig.D[0]).reshape(2)
            centre_cam = np.array([ray[0], ray[1], 1.0]) * depth
            # board facing the camera: board z along the camera's z, x right, y down; then roll, then tilt
            roll = _rotation([0, 0, 1], math.radians(rng.uniform(-max_roll_deg, max_roll_deg)))
            tilt_axis = np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
            R = _rotation(tilt_axis, tilt) @ roll
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = centre_cam - R @ board.centre
            if _fits(rig, board, T, border):
                poses.append(T)
                break
        else:
            raise ValueError(f"no pose found for view {k + 1}: the {board.plate_width_m:.3f} m board does not fit "
                             f"both cameras of {rig}")
    return poses


def write_calibration_folders(out: str | Path, rig: SimStereoRig, board: Chessboard, n: int = 10, seed: int = 0,
                              supersample: int = 4, **pose_options) -> list[ChessboardView]:
    """Render n calibration pairs into OUT/left/left_NN.png and OUT/right/right_NN.png, plus OUT/truth.json
    (the rig's calibration, the numbers a calibration should recover)."""
    out = Path(out)
    (out / "left").mkdir(parents=True, exist_ok=True)
    (out / "right").mkdir(parents=True, exist_ok=True)
    views = []
    rng = np.random.default_rng(seed + 1000)
    for k, pose in enumerate(calibration_poses(rig, board, n, seed, **pose_options)):
        g = rng.uniform(-0.2, 0.2, 2)
        v = render_view(rig, board, pose, noise_seed=seed * 1000 + k, supersample=supersample,
                        light_gradient=tuple(g))
        for side, img in (("left", v.left), ("right", v.right)):
            cv2.imwrite(str(out / side / f"{side}_{k + 1:02d}.png"), img[:, :, ::-1])
        views.append(v)
    rig.calibration.save(out / "truth.json")
    return views


def main(argv: list[str] | None = None) -> int:
    """`python -m hil_sim.chessboard --out DIR`: simulated calibration folders for `phenorig calibrate`."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m hil_sim.chessboard", description=main.__doc__)
    ap.add_argument("--out", required=True, help="folder for left/, right/ and truth.json")
    ap.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    ap.add_argument("--square", type=float, default=0.0254, help="square side in metres (default 0.0254)")
    ap.add_argument("--views", type=int, default=10, help="board poses (default 10)")
    ap.add_argument("--size", default="1280x1024", help="image size WxH (default 1280x1024)")
    ap.add_argument("--rig", default="turntable", choices=("turntable", "field"), help="which simulated head")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    cols, rows = (int(x) for x in a.board.lower().split("x"))
    w, h = (int(x) for x in a.size.lower().split("x"))
    rig = SimStereoRig.default(w, h) if a.rig == "turntable" else SimStereoRig.field_side_view(w, h)
    write_calibration_folders(a.out, rig, Chessboard(cols, rows, a.square), a.views, a.seed)
    print(f"wrote {a.views} pairs to {a.out}/left and {a.out}/right, the rig's calibration to {a.out}/truth.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
