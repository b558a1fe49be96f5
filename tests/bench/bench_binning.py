"""Paper 000's binning question at 1 m: match the full 2560x2048 pair, or bin it 2x2 first?

Paper 000 matched its nadir wheat pairs (50 mm baseline, 16 mm lens, 5 um pixels, ~1 m to the
canopy) after 2x2 binning, and found the binned maps better: lab leaf area +51..58 % systematic
error binned against +66..82 % at full size, Delaunay tilt MAE 6.2-7.4 deg against 6.4-11.7 deg,
and ten times faster. The cause it names is the stair-step effect: depth noise and quantisation
make a 2.5D mesh rough, and a rough mesh has too much area and too steep triangles.

Here: the simulator's wheat plots rendered at 2560x2048 with paper 000's optics, matched by
``analysis.disparity`` at full size (``binning=1``) and binned (``binning=2``, the map brought
back to full size), and by paper 000's own matcher (SGBM, 15 px blocks, uniqueness 5, no
post-processing) both ways. Both maps are scored on the plant pixels of the rectified left view against
the exact disparity of the rendered surface:

- ``bad1``: share of plant pixels more than 1 full-size pixel off (or without a disparity);
- ``depth_mae``, ``depth_median_error``: mean and median |Z - Z_true| over plant pixels with a
  disparity, mm;
- ``mesh_area_excess``: the plant surface meshed on the same image grid (every 8 full-size
  pixels, paper 000's giant-triangle cut) from the measured depth, against the same mesh (same
  pixels) from the exact depth, in %: the stair-step inflation of the leaf area;
- ``mesh_tilt_error``: mean tilt of those triangles (paper 000's Delaunay MTA), measured minus exact;
- ``density``: share of plant pixels with a disparity (paper 000's SGBM leaves holes, ours fills);
- ``s_per_pair``: wall time of the matcher, median over the plots.

Rerun: ``.venv/bin/python -m tests.bench --only bench_binning``.
"""

from __future__ import annotations

import time

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_binning"
SEEDS = range(4)
FULL = (2560, 2048)
MESH_STEP = 8  # full-size pixels between mesh vertices (4 binned pixels, about 2.5 mm on the leaves)
# name -> (matcher, binning): phenorig's refined matcher, and paper 000's own SGBM (15 px blocks, uniqueness 5)
VARIANTS = {"full": ("refined", 1), "binned": ("refined", 2),
            "paper_sgbm_full": ("paper_sgbm", 1), "paper_sgbm_binned": ("paper_sgbm", 2)}
PAPER_BLOCK = 15  # paper 000: "a window size of 15 pixels provided the best results regardless of the image size"


def fig(name: str, value: float, unit: str) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": CMD}


def paper_sgbm(left, right, lo: int, num: int, binning: int) -> np.ndarray:
    """Paper 000's matcher: gray, optional 2x2 mean binning, SGBM with 15 px blocks and uniqueness 5."""
    import cv2

    from analysis.stereo import SgbmParams, sgbm_disparity

    h, w = left.shape[:2]
    gray = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in (left, right)]
    if binning == 2:
        gray = [cv2.resize(g, (w // 2, h // 2), interpolation=cv2.INTER_AREA) for g in gray]
    p = SgbmParams(min_disparity=lo // binning, num_disparities=num // binning, block_size=PAPER_BLOCK,
                   uniqueness_ratio=5)
    d = sgbm_disparity(*gray, p)
    if binning == 2:
        d = cv2.resize(d * 2.0, (w, h), interpolation=cv2.INTER_NEAREST)
    return d


def mesh_area_and_tilt(disp: np.ndarray, mask: np.ndarray, rect) -> tuple[float, float]:
    """Area (m2) and mean triangle tilt (deg) of the grid mesh of the masked pixels."""
    import cv2

    from analysis.canopy.geometry import grid_mesh, triangle_areas_tilts

    d = np.where(np.isfinite(disp) & (disp > 0), disp, 0).astype(np.float32)
    points = cv2.reprojectImageTo3D(d, rect.Q)
    valid = mask & (d > 0)
    verts, faces = grid_mesh(points, valid, step=MESH_STEP, focal_px=rect.focal_px)
    up = rect.world_from_rectified()[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    areas, tilts, _ = triangle_areas_tilts(verts, faces, up)
    return float(areas.sum()), float(tilts.mean())


def run() -> list[dict]:
    from analysis.disparity import DisparitySettings, compute_disparity
    from analysis.stereo import Rectifier
    from protocol import labels as L
    from tests.bench.bench_canopy import plot, render_pair
    from tests.bench.bench_stereo import exact_disparity

    scores: dict[str, dict[str, list[float]]] = {v: {} for v in VARIANTS}
    for seed in SEEDS:
        scene, rig, c = plot(seed, FULL)
        out = render_pair(scene, rig, c["white_dn"], seed)
        rect = Rectifier.from_calibration(rig.calibration)
        left, right = rect.rectify(out.left.image, out.right.image)
        truth, _ = exact_disparity(rig, out, rect)
        labels = rect.rectify_left_labels(out.left.labels)
        plant = L.is_plant(labels) & np.isfinite(truth)
        d = truth[np.isfinite(truth) & (truth > 0)]
        lo = max(0, int(np.floor(d.min() * 0.95)))
        num = int(np.ceil((d.max() * 1.05 - lo) / 32.0)) * 32  # a multiple of 16 at both sizes
        fb = rect.focal_px * rect.baseline_m
        for name, (matcher, binning) in VARIANTS.items():
            t0 = time.perf_counter()
            if matcher == "refined":
                disp = compute_disparity(left, right, DisparitySettings(min_disparity=lo, num_disparities=num,
                                                                        binning=binning))
            else:
                disp = paper_sgbm(left, right, lo, num, binning)
            seconds = time.perf_counter() - t0
            err = np.abs(disp - truth)[plant]
            matched = plant & np.isfinite(disp) & (disp > 0)  # both meshes on the same pixels
            area, tilt = mesh_area_and_tilt(disp, matched, rect)
            area_t, tilt_t = mesh_area_and_tilt(truth, matched, rect)
            with np.errstate(divide="ignore", invalid="ignore"):
                dz = np.abs(fb / disp - fb / truth)[plant]
            s = scores[name]
            for key, value in (("bad1", 100 * float(np.mean(~(err <= 1.0)))),
                               ("depth_mae", 1000 * float(np.nanmean(np.where(np.isfinite(dz), dz, np.nan)))),
                               ("depth_median_error", 1000 * float(np.nanmedian(np.where(np.isfinite(dz), dz, np.nan)))),
                               ("mesh_area_excess", 100 * (area / area_t - 1)),
                               ("mesh_tilt_error", tilt - tilt_t), ("s_per_pair", seconds),
                               ("density", 100 * float(matched.sum() / plant.sum()))):
                s.setdefault(key, []).append(value)
        print(f"   seed {seed}: " + "; ".join(
            f"{n} bad1 {scores[n]['bad1'][-1]:.1f} %, area {scores[n]['mesh_area_excess'][-1]:+.1f} %, "
            f"tilt {scores[n]['mesh_tilt_error'][-1]:+.1f} deg, {scores[n]['s_per_pair'][-1]:.1f} s"
            for n in VARIANTS), flush=True)
    units = {"bad1": "% of plant pixels (> 1 full-size px off)", "depth_mae": "mm", "depth_median_error": "mm",
             "mesh_area_excess": "% (mean over plots)", "mesh_tilt_error": "deg (mean over plots)",
             "s_per_pair": "s (median over plots)", "density": "% of plant pixels with a disparity"}
    figures = []
    for name, s in scores.items():
        for key, values in s.items():
            value = np.median(values) if key == "s_per_pair" else np.mean(values)
            figures.append(fig(f"canopy_2560x2048_{name}_{key}", value, units[key]))
    figures.append(fig("canopy_2560x2048_plots", len(SEEDS), "plots (canopy seeds 0..)"))
    return figures


if __name__ == "__main__":
    for f in run():
        print(f"{f['name']:<48} {f['value']:10.4g} {f['unit']}")
