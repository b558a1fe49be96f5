"""Turntable path (paper 004) accuracy over 10 scene seeds, and what ICP recovers of a wrong turntable pose.

Each seed is the full demo scan (8 views, 1280x1024, ~20-40 s per seed) analysed
against the simulator's exact truth. Leaves are matched to true leaves by the
majority simulator label of their points (analysis.evaluation.match_leaves).
Paper figures beside ours: paper 003 leaf area MAPE 3.68 %, plant height MAPE
6.18 %; paper 004 leaf detection recall 0.97 / precision 0.89, Table 3 mean
errors: leaf length 6.6 mm (4.87 % of plant height), width 5.08 mm (3.76 %),
internode 10.92 mm (7.28 %). Internodes two ways: ours from the leaf bases
(``internode_distance``) and paper 004's from the leaf centres
(``internode_distance_paper_centres``).

ICP: seeds 0-2 are re-analysed with every view's turntable angle off by a
random +-3 deg and the turntable axis 5.8 mm off (the calibration's camera
pose shifted), with ICP off and on.

The accuracy figures again on the second look (hil_sim/looks.py, ``[sim] look = "second"``: obovate serrated
leaves in yellow-green, blue-green or purple-veined colours, sand / peat / gravel / mulch in the pot, a warm
white balance, another gamma, blur, noise and a brighter right camera), on plants 20..24 that nothing was chosen
on, carry the suffix ``_second_look``.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

SEEDS = tuple(range(10))
SECOND_LOOK_SEEDS = tuple(range(20, 25))  # the second look (hil_sim/looks.py): never looked at to choose anything
ICP_SEEDS = (0, 1, 2)
CMD = ".venv/bin/python -m tests.bench --only bench_turntable"


def scan_second_look(out: Path, seed: int):
    """`phenorig demo`'s scan and analysis of the seed's plant in the second look (``[sim] look``)."""
    from analysis.pipeline import analyze
    from device.acquisition.scan import run_scan
    from device.rig import Rig, config

    cfg = config.load(config.builtin("sim")).with_values(sim={"seed": seed, "look": "second"})
    with Rig(cfg) as rig:
        run_scan(rig, out / "scan.mcap")
    return analyze(out / "scan.mcap", out, rrd=False)


def second_look() -> list[dict]:
    """The headline accuracy figures on the second look's plants (hil_sim/looks.py), named ``*_second_look``."""
    rel: dict[str, list[float]] = {}
    signed: dict[str, list[float]] = {}
    absm: dict[str, list[float]] = {}
    pct_height: dict[str, list[float]] = {}
    recall, precision = [], []
    for seed in SECOND_LOOK_SEEDS:
        with tempfile.TemporaryDirectory() as d:
            result = scan_second_look(Path(d), seed)
        _collect(result, rel, signed, absm, pct_height)
        det = result.diagnostics["leaf_detection"]
        recall.append(det["recall"])
        precision.append(det["precision"])
    return [{**f, "name": f["name"] + "_second_look",
             "note": f"second look (hil_sim/looks.py), seeds {SECOND_LOOK_SEEDS[0]}-{SECOND_LOOK_SEEDS[-1]}"}
            for f in accuracy_figures(rel, signed, absm, pct_height, recall, precision)]


def accuracy_figures(rel, signed, absm, pct_height, recall, precision) -> list[dict]:
    figs = []
    for trait in ("plant_height", "leaf_area", "plant_width", "convex_hull_volume", "surface_area"):
        if trait in rel:
            figs.append(fig(f"turntable_{trait}_mape", 100 * np.mean(rel[trait]), "%"))
            figs.append(fig(f"turntable_{trait}_mean_signed_error", 100 * np.mean(signed[trait]), "%"))
    if "mean_tilt_angle" in absm:
        figs.append(fig("turntable_mean_tilt_angle_mae_deg", np.mean(absm["mean_tilt_angle"]), "deg"))
    if "leaf/leaf_area" in rel:
        figs.append(fig("turntable_per_leaf_leaf_area_mape", 100 * np.mean(rel["leaf/leaf_area"]), "%"))
        figs.append(fig("turntable_per_leaf_mean_tilt_angle_mae_deg", np.mean(absm["leaf/mean_tilt_angle"]), "deg"))
    figs.append(fig("turntable_leaf_detection_recall", np.mean(recall), "1"))
    figs.append(fig("turntable_leaf_detection_precision", np.mean(precision), "1"))
    for trait, name in (("leaf_length", "leaf_length"), ("leaf_width", "leaf_width"),
                        ("internode_distance", "internode_distance"),
                        ("centre_internode_distance", "internode_distance_paper_centres")):
        if trait in absm:
            figs.append(fig(f"turntable_{name}_mae_m", np.mean(absm[trait]), "m"))
            figs.append(fig(f"turntable_{name}_error_pct_of_height", 100 * np.mean(pct_height[trait]), "%"))
    return figs


def run() -> list[dict]:
    from analysis.logread import LogReader
    from analysis.turntable.analyze import analyze_log as analyze_turntable
    from analysis.turntable.settings import AnalysisSettings
    from host.demo import run_demo

    rel: dict[str, list[float]] = {}
    signed: dict[str, list[float]] = {}
    absm: dict[str, list[float]] = {}
    pct_height: dict[str, list[float]] = {}
    recall, precision, icp_rows = [], [], {"off": [], "on": []}
    for seed in SEEDS:
        with tempfile.TemporaryDirectory() as d:
            _, result = run_demo(d, seed=seed, rrd=False, echo=lambda *a: None)
            _collect(result, rel, signed, absm, pct_height)
            det = result.diagnostics["leaf_detection"]
            recall.append(det["recall"])
            precision.append(det["precision"])
            if seed in ICP_SEEDS:
                reader = LogReader(Path(d) / "scan.mcap")
                for mode in ("off", "on"):
                    perturbed = PerturbedReader(reader, seed)
                    res = analyze_turntable(perturbed, perturbed_info(reader.info()), Path(d) / f"icp-{mode}",
                                            rrd=False, settings=AnalysisSettings(icp=(mode == "on")))
                    rows = {(r["sample"], r["trait"]): r for r in res.truth_rows}
                    corrections = res.diagnostics.get("icp_corrections") or [np.eye(4)] * len(perturbed.used)
                    icp_rows[mode].append({"rows": rows, "pose_mm": pose_errors_mm(perturbed.used, corrections)})
    figs = accuracy_figures(rel, signed, absm, pct_height, recall, precision)
    for mode in ("off", "on"):
        runs = icp_rows[mode]
        pose = np.concatenate([r["pose_mm"][1:] for r in runs])
        figs.append(fig(f"turntable_perturbed_icp_{mode}_view_misregistration_mean_mm", np.mean(pose), "mm"))
        figs.append(fig(f"turntable_perturbed_icp_{mode}_view_misregistration_max_mm", np.max(pose), "mm"))

        def mean_of(trait, key, per_leaf=False):
            vals = [row[key] for r in runs for (sample, t), row in r["rows"].items()
                    if t == trait and (sample != "plant") == per_leaf]
            return float(np.mean(vals)) if vals else float("nan")

        figs.append(fig(f"turntable_perturbed_icp_{mode}_leaf_area_mape", 100 * mean_of("leaf_area", "rel_error"), "%"))
        figs.append(fig(f"turntable_perturbed_icp_{mode}_mean_tilt_angle_mae_deg",
                        mean_of("mean_tilt_angle", "abs_error"), "deg"))
        figs.append(fig(f"turntable_perturbed_icp_{mode}_convex_hull_volume_mape",
                        100 * mean_of("convex_hull_volume", "rel_error"), "%"))
        figs.append(fig(f"turntable_perturbed_icp_{mode}_plant_width_mape", 100 * mean_of("plant_width", "rel_error"), "%"))
        figs.append(fig(f"turntable_perturbed_icp_{mode}_leaf_length_mae_m",
                        mean_of("leaf_length", "abs_error", per_leaf=True), "m"))
        figs.append(fig(f"turntable_perturbed_icp_{mode}_leaf_count_error", mean_of("leaf_count", "abs_error"), "1"))
    return figs + second_look()


PROBE = np.array([[0.15, 0.0, 0.2], [-0.15, 0.0, 0.35], [0.0, 0.15, 0.25], [0.0, -0.15, 0.15]])
AXIS_SHIFT = np.array([0.005, -0.003, 0.0])


def pose_errors_mm(used, corrections) -> np.ndarray:
    """Per view: largest displacement (mm) of probe points 15 cm from the axis under the view's final pose
    error relative to view 0's (the recorded angle's error, the axis shift, then the ICP correction)."""
    from analysis import cloud
    from analysis.turntable.views import rz

    net = []
    for (angle, error), C in zip(used, corrections):
        W = rz(-error)
        W[:3, 3] = rz(-(angle + error))[:3, :3] @ AXIS_SHIFT  # points seen with the shifted calibration
        net.append(np.asarray(C) @ W)
    ref = np.linalg.inv(net[0])
    return np.array([1000 * np.abs(cloud.transform(PROBE, ref @ N) - PROBE).max() for N in net])


def _collect(result, rel, signed, absm, pct_height) -> None:
    height = next(r["truth"] for r in result.truth_rows if r["sample"] == "plant" and r["trait"] == "plant_height")
    for r in result.truth_rows:
        if r["sample"].startswith("plant/centre_internode_"):
            key = "centre_internode_distance"  # paper 004's own method: leaf centres
        elif r["sample"] == "plant" or r["trait"] in ("leaf_length", "leaf_width", "internode_distance"):
            key = r["trait"]
        else:
            key = "leaf/" + r["trait"]
        rel.setdefault(key, []).append(r["rel_error"])
        signed.setdefault(key, []).append((r["measured"] - r["truth"]) / r["truth"] if r["truth"] else float("nan"))
        absm.setdefault(key, []).append(r["abs_error"])
        pct_height.setdefault(key, []).append(r["abs_error"] / height)


class PerturbedReader:
    """A log reader whose pairs carry a wrong turntable angle (seeded, +-3 deg; view 0 exact)."""

    def __init__(self, reader, seed: int):
        self.reader, self.path = reader, reader.path
        self.errors = np.random.default_rng([seed, 77]).uniform(-3.0, 3.0, 64)

    def pairs(self, truth: bool = True):
        self.used = []  # (true angle, error) per pair, radians
        for i, pair in enumerate(self.reader.pairs(truth=truth)):
            error = math.radians(self.errors[i]) if i else 0.0
            self.used.append((pair.turntable_angle_rad, error))
            pair.turntable_angle_rad += error
            yield pair

    def sim_images(self, sequences=None):
        return self.reader.sim_images(sequences)


def perturbed_info(info):
    """The log's info with the camera pose shifted 5 mm / -3 mm horizontally: the turntable axis calibrated off."""
    wfl = np.array(info.calibration.world_from_left, dtype=float)
    wfl[:3, 3] += AXIS_SHIFT
    return dataclasses.replace(info, calibration=dataclasses.replace(info.calibration, world_from_left=wfl))


def fig(name: str, value: float, unit: str) -> dict:
    return {"name": name, "value": float(value), "unit": unit, "command": CMD}
