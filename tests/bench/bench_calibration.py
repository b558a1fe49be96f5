"""Chessboard stereo calibration against the simulator's exact rig: focal, baseline, RMS, 3D error.

Boards as the papers give them: paper 004's 9x6 board of 25.4 mm squares in 10 poses, paper 000's
40 mm squares (its view count is not given: 10 here), on the default 1280x1024 turntable head
(fx 1200 px, 89 mm baseline), the 93-degree field head (fx 540 px) and, with the 40 mm board,
paper 000's nadir canopy head (hil_sim/canopy.py: fx 1600 px, 50 mm baseline). The views go through the
same code as `phenorig calibrate` (analysis.calibrate.calibrate_pairs; PNG folders are lossless,
so this skips only the file round trip). Errors are the worst over PHENORIG_BENCH_SEEDS (default 3)
sets of poses and noise, both cameras, fx and fy.
"""

from __future__ import annotations

import os
import time

import cv2
import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_calibration"
SEEDS = int(os.environ.get("PHENORIG_BENCH_SEEDS", "3"))


def fig(name: str, value: float, unit: str) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": CMD}


def triangulation_error(calib, rig, board) -> float:
    """Largest relative 3D error of board corners at 4 fresh poses, triangulated with calib from exact pixels."""
    from hil_sim.chessboard import calibration_poses, true_corners

    worst = 0.0
    for T in calibration_poses(rig, board, n=4, seed=99):
        xl = cv2.undistortPoints(true_corners(rig, 0, board, T).reshape(-1, 1, 2), calib.left.K, calib.left.D)
        xr = cv2.undistortPoints(true_corners(rig, 1, board, T).reshape(-1, 1, 2), calib.right.K, calib.right.D)
        X = cv2.triangulatePoints(np.hstack([np.eye(3), np.zeros((3, 1))]),
                                  np.hstack([calib.R, calib.T.reshape(3, 1)]), xl.reshape(-1, 2).T, xr.reshape(-1, 2).T)
        X = (X[:3] / X[3]).T
        truth = board.object_points @ T[:3, :3].T + T[:3, 3]
        worst = max(worst, float((np.linalg.norm(X - truth, axis=1) / np.linalg.norm(truth, axis=1)).max()))
    return worst


def one_config(prefix: str, rig, square_m: float, n: int = 10) -> list[dict]:
    from analysis import calibrate
    from hil_sim.chessboard import Chessboard, calibration_poses, render_view

    board = Chessboard(9, 6, square_m)
    spec = calibrate.Board(9, 6, square_m)
    focal, base, rms, pp, tri, corner_err, render_s, calib_s = [], [], [], [], [], [], [], []
    for seed in range(SEEDS):
        views = []
        rng = np.random.default_rng(seed + 1000)
        for k, pose in enumerate(calibration_poses(rig, board, n, seed)):
            t0 = time.perf_counter()
            views.append(render_view(rig, board, pose, noise_seed=seed * 1000 + k,
                                     light_gradient=tuple(rng.uniform(-0.2, 0.2, 2))))
            render_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        r = calibrate.calibrate_pairs([(f"view {k}", v.left, v.right) for k, v in enumerate(views)], spec)
        calib_s.append(time.perf_counter() - t0)
        c = r.calibration
        for cam, got in ((0, c.left), (1, c.right)):
            focal += [abs(got.K[i, i] / rig.K[cam][i, i] - 1) * 100 for i in (0, 1)]
            pp.append(float(np.abs(got.K[:2, 2] - rig.K[cam][:2, 2]).max()))
        base.append(abs(c.baseline_m / np.linalg.norm(rig.T) - 1) * 100)
        rms.append(r.rms_px)
        tri.append(triangulation_error(c, rig, board) * 100)
        if seed == 0:
            for v in views:
                for img, truth in ((v.left, v.corners_left), (v.right, v.corners_right)):
                    found = calibrate.find_corners(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), spec).reshape(-1, 2)
                    d = min((np.linalg.norm(f - truth, axis=1) for f in (found, found[::-1])), key=np.mean)
                    corner_err.append(d)
    corner_rms = float(np.sqrt(np.mean(np.concatenate(corner_err) ** 2)))
    return [
        fig(f"{prefix}focal_error_pct", max(focal), "%"),
        fig(f"{prefix}baseline_error_pct", max(base), "%"),
        fig(f"{prefix}rms_px", max(rms), "px"),
        fig(f"{prefix}principal_point_error_px", max(pp), "px"),
        fig(f"{prefix}triangulation_error_pct", max(tri), "%"),
        fig(f"{prefix}corner_error_rms_px", corner_rms, "px"),
        fig(f"{prefix}seconds", float(np.median(calib_s)), "s"),
        fig(f"{prefix}render_pair_seconds", float(np.median(render_s)), "s"),
    ]


def run() -> list[dict]:
    from hil_sim.optics import SimStereoRig

    rig = SimStereoRig.default()
    figures = one_config("calibration_", rig, 0.0254)  # paper 004: 9x6, 25.4 mm, 10 poses
    figures += one_config("calibration_40mm_", rig, 0.040)  # paper 000's 40 mm squares
    figures += one_config("calibration_field_rig_", SimStereoRig.field_side_view(), 0.0254)
    try:  # paper 000's nadir canopy head (fx 1600 px, 50 mm baseline) with its own 40 mm board
        from hil_sim.canopy import nadir_rig
    except ImportError:
        return figures
    figures += one_config("calibration_nadir_rig_40mm_", nadir_rig(), 0.040)
    return figures


if __name__ == "__main__":
    for f in run():
        print(f"{f['name']:<48} {f['value']:>10.4g} {f['unit']}")
