"""Paper 003's analysis: a potted seedling seen from above, traits per plant and per leaf of each pair.

Per pair (the rectified left view is the reference):

1. rectify, and match (analysis.disparity.compute_disparity: SGBM with the
   left-right check and hole filling; pairs wider than ``match_width_px`` are
   matched 2x2-binned), over the depths from the belt/soil up to ``max_top_m``;
2. plant pixels by colour (analysis.segment.plant_mask), their edge decided at
   the half-leaf point of excess green (``leaf_mask``);
3. petioles and the stem off: a morphological opening of ``petiole_opening_m``
   (paper 003: "morphological opening operation is used to remove the stem");
   what the opening took goes back unless it is long (``petiole_min_length_m``)
   and thin (``petiole_max_width_m``): teeth, tips and the foreshortened lobes
   of steep leaves are blade;
4. leaf instances: connected blade regions, cut where the smoothed depth has
   a kink or step (a leaf lying over another), the fragments merged again
   where their fitted surfaces meet (the same leaf; a fragment with too few
   trustworthy depths joins its longest-bordering neighbour); regions under
   ``min_leaf_area_m2`` (the hub where the petioles meet) are not leaves;
5. per leaf a smooth surface: disparity as a cubic in image coordinates,
   fitted with trimming to the disparities that passed the left-right check
   (a plane has disparity linear in the pixel coordinates, so this is exact
   for planes), every leaf pixel lifted onto it;
6. leaf area: the Delaunay triangulation of the pixel lattice (each cell in
   two triangles) lifted to 3D, with the half-pixel outline correction of
   analysis.traits.LeafSurface (2 x vertices / triangles, exact on a lattice);
7. reference planes by RANSAC: the soil, and above it the pot rim;
   plant height (paper 003): from the pot rim to the highest leaf point (the
   leaf's crest refitted locally);
8. shape traits (analysis.leaf_shape): each leaf's mask mapped onto its own
   best-fit plane (inverse mapping through the fitted surface) at the
   image's resolution there, then the 19 traits of that flat mask;
9. shape class (analysis.shape_classifier, paper 003's SVM): per leaf from its
   traits, and the plant's as the class with the most leaf area.

Samples are ``pair_NNNN/plant`` and ``pair_NNNN/leaf_KK``, leaves numbered by
decreasing area (a simulated log's leaves are matched to the true ones
afterwards, by analysis.evaluation). The depth searched starts from the
cameras' height above the belt: the calibration's ``world_from_left`` or
``camera_height_m`` (then the cameras look straight down), one of which the
log must have. Leaf area counts what the cameras see: the parts of a leaf
hidden under another are missed (paper 003 recovers them only for round
leaves, by ellipse fitting; not done here).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from protocol.errors import UserError

from .. import cloud, evaluation, leaf_shape
from ..logread import LogError, LogReader
from ..perlog import PerLog
from ..results import Result
from ..stereo import Rectifier
from ..traits import Trait
from .pair import SeedlingAnalyzer, camera_height
from .settings import SeedlingSettings


def pair_traits(view: dict, analyzer: SeedlingAnalyzer, sample: str, leaf_names: list[str],
                classifier=None) -> tuple[list, dict]:
    """Trait rows of one pair: the plant and each leaf; with a ``classifier`` (analysis.shape_classifier's
    ShapeClassifier) each leaf's shape class and the plant's too."""
    T = Trait
    out: list = []
    diag: dict = {}
    planes = view["planes"]
    leaves = view["leaves"]
    area_method = "Delaunay mesh of the leaf pixels lifted onto a cubic disparity surface, outline-corrected"
    ref = planes["rim"] or planes["soil"]
    if ref is not None and leaves:
        n, d, _ = ref
        top = max(analyzer.leaf_top(lf, view["checked"], n, d, view["px_m"]) for lf in leaves)
        what = "pot rim" if planes["rim"] else "soil (no pot rim found)"
        out.append(T(f"{sample}/plant", "plant_height", top, "m",
                     f"highest leaf point above the {what} plane (RANSAC), along its normal"))
        diag["reference"] = what
    out.append(T(f"{sample}/plant", "leaf_area", float(sum(lf["area"] for lf in leaves)), "m2",
                 "sum over leaves of the " + area_method))
    out.append(T(f"{sample}/plant", "leaf_count", float(len(leaves)), "1",
                 "blade regions after the petiole opening, split at depth jumps"))
    for leaf, name in zip(leaves, leaf_names):
        out.append(T(f"{sample}/{name}", "leaf_area", leaf["area"], "m2", area_method))
        if leaf.get("shape"):
            for k in leaf_shape.FEATURES:
                out.append(T(f"{sample}/{name}", k, leaf["shape"][k], leaf_shape.unit(k),
                             "paper 003 trait of the leaf mask mapped onto its best-fit plane"))
    if classifier is not None:
        out += classifier.trait_rows(leaves, leaf_names, sample)
    return out, diag


def leaf_names(view: dict) -> list[str]:
    """Names of the pair's leaves, by decreasing area: leaf_00 the largest."""
    order = np.argsort([-lf["area"] for lf in view["leaves"]], kind="stable")
    names = [""] * len(order)
    for rank, i in enumerate(order):
        names[i] = f"leaf_{rank:02d}"
    return names


class PairJob:
    """One worker's seedling analysis of a pair (analysis.pairpool): its trait rows, diagnostics, leaf points,
    what scoring needs (the plant mask packed, each leaf's pixels) and, for the rrd, the view; only these cross
    back to analyze_log."""

    def __init__(self, calibration, settings: SeedlingSettings | None, rrd: bool):
        self.rect = Rectifier.from_calibration(calibration)
        self.analyzer = SeedlingAnalyzer(self.rect, settings)
        self.classifier = None
        if self.analyzer.s.shape_traits and self.analyzer.s.shape_classes:
            from ..shape_classifier import ShapeClassifier

            self.classifier = ShapeClassifier.load()
        self.rrd = rrd

    def __call__(self, pair, timings: dict) -> dict:
        view = self.analyzer.process(pair, timings)
        sample = f"pair_{pair.sequence:04d}"
        names = leaf_names(view)
        rows, d = pair_traits(view, self.analyzer, sample, names, self.classifier)
        order = sorted(range(len(names)), key=names.__getitem__)
        evidence = {"sample": sample, "sequence": pair.sequence, "mask": evaluation.pack_mask(view["mask"]),
                    "leaves": [(names[i], view["leaves"][i]["rows"].astype(np.uint16),
                                view["leaves"][i]["cols"].astype(np.uint16)) for i in order]}
        pts = [self.analyzer.to_world(lf["points"]) for lf in view["leaves"]]
        cols = [view["left"][lf["rows"], lf["cols"]] for lf in view["leaves"]]
        points = np.concatenate(pts) if pts else np.zeros((0, 3))
        colours = np.concatenate(cols) if cols else np.zeros((0, 3), np.uint8)
        if self.rrd:
            view["points"], view["colors"] = points[::4], colours[::4]
        return {"sample": sample, "rows": rows, "reference": d.get("reference"), "evidence": evidence,
                "points": points, "colours": colours, "view": view if self.rrd else None}


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True,
                settings: SeedlingSettings | None = None, workers: int | None = None) -> Result:
    """`phenorig analyze` of a seedling log (analysis/pipeline.py dispatches here); the pairs are analysed on
    ``workers`` processes (default: every core; analysis.pairpool)."""
    out = Path(out)
    try:
        camera_height(info.calibration)
    except UserError as e:
        raise LogError(f"{reader.path}: {e}") from None
    measured, evidence, diag = [], [], {"segmentation_accuracy": [], "reference": []}
    clouds, colours = [], []
    with PerLog(reader, info, out, rrd) as run:
        for n, pair, res in run.analysed(PairJob, (info.calibration, settings, rrd), workers):
            measured += res["rows"]
            diag["reference"].append(res["reference"])
            if info.sim_truth is not None:  # what the scoring step needs; kept only when there is truth to score
                evidence.append(res["evidence"])
            if len(res["points"]):
                clouds.append(res["points"])
                colours.append(res["colours"])
            run.log_view(n, pair, res["view"])
        if clouds:
            cloud.write_ply(out / "cloud.ply", np.concatenate(clouds), np.concatenate(colours))

        def score():
            return evaluation.score_seedling(reader, info, run.rect, measured, evidence, out, diag)

        return run.finish(measured, diag, score if info.sim_truth is not None else None)
