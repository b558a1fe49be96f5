"""One nadir pair of a canopy log (paper 000): disparity, segmentation, the ground, heights, surfaces, tilts."""

from __future__ import annotations

import time

import cv2
import numpy as np

from protocol import labels as L

from .. import cloud, segment
from . import geometry as canopy
from ..disparity import LOW_MATCH_FRACTION, DisparitySettings, bare_settings, compute_disparity_details
from ..results import tick
from ..stereo import Rectifier


from .settings import CanopySettings


class CanopyPairAnalyzer:
    """Traits of one rectified nadir pair; built once per calibration."""

    def __init__(self, rect: Rectifier, settings: CanopySettings | None = None, svm=None, three=None):
        self.rect = rect
        self.s = settings or CanopySettings()
        calib = rect.calib
        self.size = tuple(calib.image_size)
        self.footprint = canopy.footprint_mask(calib.left.K, self.size, rect.P1, rect.R1)
        rays_left = canopy.footprint_corner_rays(calib.left.K, self.size)
        self.corner_rays = rays_left @ np.asarray(rect.R1).T  # rectified frame
        self.ground_from_calibration = calibration_ground(rect)
        self.svm = svm or segment.SvmSegmenter.load()
        self.three = three
        if self.three is None and self.s.three_class:
            self.three = segment.ThreeClassSegmenter.load()

    # -- stereo
    def disparity(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(filled, checked) disparity: the dense map for surfaces, and only the left-right consistent
        pixels for heights and the ground (filling is "accessory" for height, paper 000). Both matchers
        search only the plot's disparities (analysis.disparity.scene_range) inside the depth interval's."""
        lo, num = self.rect.disparity_range(self.s.depth_min_m, self.s.depth_max_m)
        search = dict(search="auto", search_percentiles=self.s.range_percentiles, search_margin=self.s.range_margin_px)
        if self.s.disparity == "refined":  # tuned with the second pass's check
            s = DisparitySettings(min_disparity=lo, num_disparities=num, lr_check="full", edge_median_px=0, **search)
        else:  # paper 000's SGBM: the one call, its own check only
            s = bare_settings(lo, num, block_size=self.s.block_size, uniqueness=self.s.uniqueness, **search)
        r = compute_disparity_details(left, right, s)
        return r.disparity, r.checked

    def points_map(self, disp: np.ndarray) -> np.ndarray:
        """HxWx3 rectified-camera points, NaN without a disparity or outside the depth interval."""
        out = cloud.reproject_map(disp, self.rect.Q)
        with np.errstate(invalid="ignore"):
            out[~((out[..., 2] >= self.s.depth_min_m) & (out[..., 2] <= self.s.depth_max_m))] = np.nan
        return out

    # -- one pair
    def analyze(self, left_raw: np.ndarray, right_raw: np.ndarray, timings: dict | None = None,
                disparity: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
        """Traits (name -> (value, unit, method)) and diagnostics of one pair.

        disparity: (filled, checked) rectified maps to use instead of matching (tests of the later steps)."""
        timings = {} if timings is None else timings
        t = time.perf_counter()
        left, right = self.rect.rectify(left_raw, right_raw)
        t = tick(timings, "rectify", t)
        disp, checked = self.disparity(left, right) if disparity is None else disparity
        t = tick(timings, "disparity", t)
        matched = float(np.isfinite(checked).mean())
        if matched < LOW_MATCH_FRACTION:  # not a pair this calibration can match: its traits would be noise
            reason = (f"only {100 * matched:.1f} % of pixels passed the left-right check ({100 * LOW_MATCH_FRACTION:.0f} "
                      "% needed): not a rectifiable stereo pair of this calibration (swapped, another rig, or blank?)")
            return {"traits": {}, "diagnostics": {"matched_share": matched, "skipped": reason}, "left": left,
                    "disparity": disp, "mask": np.zeros(left.shape[:2], bool), "spike": None, "classes": None}
        classified = self.svm.plant_mask(left_raw, median_ksize=1)  # the camera's own pixels, before resampling
        plant = self._plant_mask(classified, None, self.svm.median_ksize)
        t = tick(timings, "segment", t)
        P = self.points_map(checked)
        valid = np.isfinite(P[..., 2])
        soil_pts = P[~plant & valid]
        diag = {"soil_points": int(len(soil_pts)), "valid_share": float(valid.mean()), "matched_share": matched}
        if len(soil_pts) >= self.s.min_soil_points:
            normal, d = canopy.lowest_ground_plane(soil_pts)
            ground = "RANSAC plane of the soil pixels"
        elif self.ground_from_calibration is not None:  # a closed canopy: the ground where the rig says it is
            normal, d = self.ground_from_calibration
            ground = "the calibration's camera pose or height (too little soil seen)"
        else:
            reason = (f"too little soil seen to fit the ground ({len(soil_pts)} points, {self.s.min_soil_points} "
                      "needed) and the calibration has neither world_from_left nor camera_height_m to place it "
                      "(give one in calibration.json)")
            return {"traits": {}, "diagnostics": {**diag, "skipped": reason}, "left": left, "disparity": disp,
                    "mask": plant, "spike": None, "classes": None}
        diag["ground"] = ground
        diag["camera_height_m"] = d
        H = canopy.heights(P, normal, d)
        plausible = valid & (H >= -0.03) & (H <= d - self.s.plausible_below_camera_m)
        t = tick(timings, "ground", t)
        spike = np.zeros_like(plant)
        classes = None
        if self.three is not None:
            plant3 = self._plant_mask(classified, plant, self.s.three_class_median_ksize)
            classes = self.three.labels(left, np.where(plausible, H, np.nan), where=plant3,
                                        stride=self.s.three_class_stride)
            spike = plant & (classes == segment.SPIKE_CLASS)
        leaf = plant & ~spike
        diag["plant_share"], diag["spike_share"] = float(plant.mean()), float(spike.mean())
        diag["plausible_height_share"] = float((plausible & plant).sum() / max(plant.sum(), 1))
        t = tick(timings, "segment_3class", t)
        fp = self.footprint
        out = {}
        seg = "SVM (RGB+HSV) soil/plant, 5x5 median"
        hp = canopy.height_percentiles(H[plant & plausible & fp])
        for k, v in hp.items():
            out[k] = (v, "m", f"percentile of plant-pixel heights above the {ground}; {seg}")
        out["plant_height"] = (canopy.highest_point(P[plant & plausible & fp], normal, d), "m",
                               ("highest plant point above the ground (1 cm voxels, SOR 50/1 with the removed "
                                "voxels joined to the kept ones given back, 5 cm clusters)"))
        w = self.size[0]
        min_px = max(5, int(self.s.min_spike_pixels_1280 * (w / 1280) ** 2))
        sth, n_spikes = canopy.spike_top_height(np.where(plausible & fp, H, np.nan), spike & fp, min_px)
        diag["spike_objects"] = n_spikes
        if n_spikes:
            out["spike_top_height"] = (sth, "m", "mean of the spike objects' 95th height percentiles (3-class ECOC)")
        # surfaces: 5x5 median filtered depth, leaf pixels only
        dsm = canopy.smooth_disparity(disp, leaf & plausible, self.s.median_ksize)
        Ps = self.points_map(dsm)
        lv = leaf & plausible & np.isfinite(Ps[..., 2])
        f = self.rect.focal_px
        verts, faces, vpix = _mesh_with_pixels(Ps, lv, self.s.mesh_step, self.s.giant_factor, f)
        cpix = vpix[faces].mean(axis=1).round().astype(int) if len(faces) else np.zeros((0, 2), int)
        inside = fp[cpix[:, 0], cpix[:, 1]] if len(faces) else np.zeros(0, bool)
        faces = faces[inside]
        area, tilt, cent = canopy.triangle_areas_tilts(verts, faces, normal)
        s1 = canopy.cross_section_s1(self.corner_rays, normal)
        mesh = (f"2.5D Delaunay mesh of leaf pixels every {self.s.mesh_step} px, {self.s.median_ksize}x"
                f"{self.s.median_ksize} median depth, giant triangles cut (visible leaf surface only)")
        lai_delaunay = canopy.lai(area, cent, normal, s1)
        out["leaf_area_delaunay"] = (float(area.sum()), "m2", mesh)
        out["lai_delaunay"] = (lai_delaunay, "m2/m2", "Delaunay leaf area / footprint ground area (paper 000); " + mesh)
        out["mean_tilt_angle_delaunay"] = (canopy.weighted_mean(tilt, area), "deg", "area-weighted triangle tilts; " + mesh)
        t = tick(timings, "mesh", t)
        gray = cv2.GaussianBlur(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), (5, 5), 0)
        scale = self.size[0] / 1280
        sizes = tuple(sorted({max(4, int(round(r * scale))) for r in self.s.roi_sizes_1280}, reverse=True))
        if self.s.roi_depth == "checked":
            Pr = self.points_map(canopy.smooth_disparity(checked, leaf & plausible, self.s.median_ksize))
            roi_valid = leaf & plausible & fp & np.isfinite(Pr[..., 2])
        else:
            Pr, roi_valid = Ps, lv & fp
        rt, ra, used = canopy.local_plane_tilts(Pr, roi_valid, gray, normal, f, sizes, self.s.min_rois,
                                                canny=self.s.canny, stride=None)
        if self.s.roi_overlap:  # the size the tiling settled on, now every half size
            rt, ra, used = canopy.local_plane_tilts(Pr, roi_valid, gray, normal, f, (used,), 1, canny=self.s.canny,
                                                    stride=max(1, used // 2))
        diag["rois"], diag["roi_size"] = int(len(rt)), int(used)
        edge_rule = "Canny-edge-free " if self.s.canny else ""
        local = (f"least-squares planes on {len(rt)} {edge_rule}{used}x{used} px leaf ROIs (paper 000's local "
                 f"fitting{', overlapping by half' if self.s.roi_overlap else ''}), area-weighted")
        out["mean_tilt_angle"] = (canopy.weighted_mean(rt, ra), "deg", local)
        for k, v in canopy.leaf_angle_distribution(rt, ra).items():
            out[k] = (v, "1", "share of leaf area per 5 deg tilt class; " + local)
        # LAI of all leaves, hidden ones included: Beer-Lambert inversion of the gap fraction seen at nadir
        # with the measured leaf angles (G = mean |cos tilt|, area-weighted); paper 000's Delaunay LAI only
        # sees the top layer
        gap_plant = self._plant_mask(classified, plant, self.s.gap_median_ksize)
        gap = float((~gap_plant & fp).sum() / fp.sum())
        g = canopy.weighted_mean(np.cos(np.radians(rt)), ra) if len(rt) else float("nan")
        lai_gap = canopy.lai_from_gap_fraction(gap, g, fp.sum())
        out["lai"] = (lai_gap, "m2/m2",
                      f"-ln(gap fraction {gap:.3f}, SVM mask unfiltered) / G, G = {g:.3f} from the local-fit tilts")
        first_hit = np.where(plausible, H, np.nan)[gap_plant & fp]
        area_gap, _ = canopy.leaf_area_from_gap_profile(first_hit, int((~gap_plant & fp).sum()), g, s1, d)
        out["leaf_area"] = (area_gap, "m2", ("gap-fraction profile over the first-hit heights (MacArthur-Horn, "
                                             f"G = {g:.3f}): each layer's LAI x the footprint's cross-section there"))
        diag["gap_fraction"], diag["g_function"] = gap, g
        tick(timings, "local_fit", t)
        return {"traits": out, "diagnostics": diag, "left": left, "disparity": disp, "mask": plant, "spike": spike,
                "classes": classes}

    def _plant_mask(self, classified: np.ndarray, plant: np.ndarray | None, median_ksize: int) -> np.ndarray:
        """The SVM's soil / plant mask of the raw left image (``classified``, unfiltered) through a median
        filter, warped into the rectified frame; ``plant``: the one with the model's filter, if made already."""
        if plant is not None and median_ksize == self.svm.median_ksize:
            return plant
        return segment.remap_mask(segment.median_mask(classified, median_ksize), self.rect.maps[0])


def calibration_ground(rect: Rectifier) -> tuple[np.ndarray, float] | None:
    """(normal, d) of the ground in the rectified frame (``canopy.heights`` convention) from the calibration: the
    world's z = 0 under its world_from_left, else a plane camera_height_m below cameras looking straight down;
    None without either."""
    calib = rect.calib
    if calib.world_from_left is not None:
        wfr = rect.world_from_rectified()
        return np.asarray(wfr[2, :3], float), float(wfr[2, 3])
    if calib.camera_height_m is not None:
        return np.array([0.0, 0.0, -1.0]), float(calib.camera_height_m)
    return None


def _mesh_with_pixels(P, valid, step, giant, f):
    """grid_mesh plus each vertex's (row, col) pixel."""
    verts, faces = canopy.grid_mesh(P, valid, step, giant, f)
    sub = valid[::step, ::step] & np.isfinite(P[::step, ::step]).all(axis=-1)
    rr, cc = np.nonzero(sub)
    return verts, faces, np.stack([rr * step, cc * step], axis=1)



def segmentation_accuracy(mask: np.ndarray, labels_raw: np.ndarray, rect: Rectifier) -> float:
    """Rectified mask against the simulator's labels warped into the rectified frame, every pixel counted
    (scoring only: the benchmarks' and analysis.evaluation's measure)."""
    return segment.accuracy(mask, L.is_plant(rect.rectify_left_labels(labels_raw)))
