"""`phenorig analyze` of a side-view field pass along a row (papers 001 and 002): traits per plant and per leaf.

A pass is many distance-triggered pairs; each plant is in several of them.
Choice: every pair is analysed on its own and each plant's traits are taken
from the pair where it is seen whole and most centred (paper 002 works per
image too), except what one side view cannot see whole: the top and the
edges across the row do not depend on where along the row the head was, so
height and width combine all the pairs that see the plant whole (a top hidden
behind leaves in one view shows in another; the single most extreme view is
skipped, it may hold a neighbour's leaf), and the height also the pairs that
cut the plant only at the image's sides, well below its top; the hull volume
is that of the plant's points from all those pairs, each moved so its stem
meets the chosen view's stem (the stem does not sway: a per-pair rigid
correction finer than the odometry), and the surface area is the chosen
view's mesh area scaled by the share of 1 cm voxels the other views add. The
leaves sway between pairs (0.13 s apart at 1.5 m/s), so merged views blur
them a little: the leaf traits stay per view. The odometry (good to centimetres, coarser than a stem) is used
to recognise the same plant in different pairs (stem position along the row =
position in the head's frame + the pair's ``distance_m``).

Per pair (paper 001's preprocessing, in its order): rectify, SGBM, reproject
into the head's frame (the calibration's ``world_from_left``: x along travel,
z up, y from the camera path to the row); background row removed by horizontal
distance (paper 001: Z < 2.0 m, the midpoint between the front and the first
background row; here ``background_cut_m``); plant-coloured pixels only (the
HSV window and 5x5 median of ``segment.plant_mask``, with the blades seen
edge-on, 1-2 px wide, that the median removes given back); 1 cm voxel grid; RANSAC ground
plane (normal within 20 deg of vertical, 3 cm inliers) removed; statistical
outliers (50 neighbours, 1 sigma; rejected voxels that continue the kept
cloud voxel by voxel, thin leaf tips, are grown back); Euclidean clusters (5 cm, at least 400
voxels). Plants along the row: stems are found as tall vertical columns of
points just above the ground (a RANSAC line each), and every voxel goes to
the stem it reaches by the shortest path through the cloud (geodesic
multi-source Dijkstra), so touching leaves of neighbours split where they meet.
The straight part of every measured leaf (the RANSAC inliers along C-M below)
seeds its plant too: a blade whose base is hidden still starts from its own
plant. The top of a plant is usually the arch of a long leaf standing over a
neighbour's stem (10-30 cm along the row from its own), where shortest paths
from the stems give it to the neighbour (in a single view the blade is often
cut from its stem by a nearer leaf); so each measured leaf is also followed
from its straight part through the voxels in its vertical plane
(``geometry.trace_leaf``, over gaps up to 6 cm), the voxels it runs through are
given to its plant (for its height only: a strayed path must not grow its
hull). Then each plant's top blade (the highest voxel, or a piece of the
cloud no stem reached) is followed down both ways in its vertical plane: the
tip hangs free, the other way comes down onto a stem line at a collar (with
the cloud going on down the stem there, not in the air above a shorter
plant), and that plant owns the blade (``claim_tops``). A blade's top stretch
that the outlier filter rejected whole, because the blade's middle is hidden,
comes back as loose voxels for this only (``rejected_pieces``), followed across
longer hidden stretches to its stem. The plant's height is the highest of its
view heights (of the views whose top is 10 cm or more out from the stem along
the row, if any; the highest view skipped with 4 or more) and of its leaves' tops
(each leaf's upper median over the pairs that followed it), a leaf's top
counting only up to 20 % above the views' height and only if its collar is
at least 40 % of that height up the stem (otherwise its path strayed onto a
neighbour's blade). The wind moves a top by about 3 % between pairs, so
the height is compared with the truth of the pair its value came from (the
truth at the chosen pair is kept in the diagnostics); the other plant traits
keep the chosen pair's truth. A second "stem" beside a plant's in one or two
pairs (a leaf's upright base) is dropped as an echo of that plant.

Leaves (paper 002): C-M-S keypoint triplets in the rectified left image come
from a ``KeypointSource`` (``keypoints``): by default the detector, which finds
them from the pair's stereo points and stems; ``--keypoints annotations`` is the
simulator's truth, an oracle only. Only the 2D keypoints are used: the 3D
lines are RANSAC fits to the stereo points along C-M and C-S (5 mm inliers,
both must score above 0.8, paper 002). C-S is at most 4 cm of stem, too short
for its direction to hold to a degree in stereo depth, so the stem direction
is the plant's stem line (RANSAC over its lowest 30 cm) when the leaf's plant
is known. Node height: where C's viewing ray passes the stem axis, above the
RANSAC ground. The truth is joined afterwards (``truth``), never seen by the
measurement.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from protocol import topics

from .. import cloud
from ..logread import LogError, LogReader
from ..perlog import PerLog
from ..results import Result, tick, truth_rows, write_truth_csv
from ..stereo import Rectifier
from . import truth as row_truth
from .heatmap import HeatmapKeypoints
from .keypoints import ANNOTATIONS, DETECTOR, GEOMETRIC, AnnotationKeypoints, KeypointSource, StemBladeKeypoints
from .pair import PairResult, RowPairProcessor
from .selection import select_pass
from .settings import RowSettings


def read_pass_records(path: Path) -> tuple[dict[int, dict], dict[int, dict]]:
    """(/rig/pair record, /sim/pair_truth) of every pair, by sequence: for evaluation and benchmarks."""
    return LogReader(path, allow_damaged=True).records(topics.PAIR), row_truth.read_pair_truths(path)


def _summed(counts) -> dict:
    total: dict = {}
    for c in counts:
        for k, v in c.items():
            total[k] = total.get(k, 0) + v
    return total


def keypoint_source(settings: RowSettings) -> KeypointSource:
    """The source ``row.keypoints`` names, with its settings (``row.heatmap.*``, ``row.geometric.*``)."""
    if settings.keypoints == DETECTOR:
        return HeatmapKeypoints(settings.heatmap)
    if settings.keypoints == GEOMETRIC:
        return StemBladeKeypoints(settings.geometric)
    if settings.keypoints == ANNOTATIONS:
        return AnnotationKeypoints()
    raise ValueError(f"unknown keypoint source {settings.keypoints!r} (choose {DETECTOR}, {GEOMETRIC} or {ANNOTATIONS})")


class RowPairJob:
    """One worker's RowPairProcessor (analysis.pairpool); the pass's per-pair truth only for the annotation oracle."""

    def __init__(self, calibration, settings: RowSettings, keypoints: KeypointSource, pair_truths: dict):
        self.proc = RowPairProcessor(Rectifier.from_calibration(calibration), settings, keypoints)
        self.pair_truths = pair_truths

    def __call__(self, pair, timings: dict) -> PairResult:
        return self.proc.process(pair, self.pair_truths.get(pair.sequence), timings)


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True, settings: RowSettings | None = None,
                keypoints: KeypointSource | None = None, workers: int | None = None) -> Result:
    """Traits per plant (plant_NN) and per leaf (plant_NN/leaf_MM) of a side-view pass; truth.csv from the
    simulator's per-pair truth when the log has it, joined after the measurement (``row_truth``). The pairs are
    processed on ``workers`` processes (default: every core; analysis.pairpool), then tracked and selected here."""
    settings = settings or RowSettings()
    try:
        keypoints = keypoints if keypoints is not None else keypoint_source(settings)
    except ValueError as e:
        raise LogError(f"row.keypoints: {e}") from None
    try:  # a settings error here, in one line, not in a worker
        RowPairProcessor(Rectifier.from_calibration(info.calibration), settings, keypoints)
    except ValueError as e:
        raise LogError(f"{reader.path}: {e}") from None
    oracle = isinstance(keypoints, AnnotationKeypoints)
    results, offsets = [], []
    pair_truths = reader.records(topics.SIM_PAIR_TRUTH) if oracle else {}  # the oracle's input, read once
    job = (info.calibration, settings, keypoints, pair_truths)
    with PerLog(reader, info, out, rrd, recording=_Recording) as run:
        for n, pair, r in run.analysed(RowPairJob, job, workers, truth=oracle):
            results.append(r)
            offsets.append(float(pair.record.get("distance_m", 0.0)))
            if run.rec:
                run.rec.log_pair(n, r, offsets[-1])
        t = time.perf_counter()
        camera = info.calibration.world_from_left[:2, 3]
        tracks, measured, sources = select_pass(results, offsets, keypoints.method, settings, (camera[0], camera[1]))
        tick(run.timings, "select", t)
        if not measured:
            raise LogError(f"{reader.path}: no plant found in its {len(results)} stereo pairs")
        pts = [r.points + [o, 0, 0] for r, o in zip(results, offsets) if r.points is not None and len(r.points)]
        if pts:
            cloud.write_ply(out / "cloud.ply", np.concatenate(pts))
        diag = {"pairs": len(results), "tracks": len(tracks),
                "triplets": sum(r.diagnostics.get("triplets", 0) for r in results),
                "triplets_rejected": sum(r.diagnostics.get("triplets_rejected", 0) for r in results),
                "triplets_rejected_by": _summed(r.diagnostics.get("triplets_rejected_by", {}) for r in results),
                "per_pair": [r.diagnostics for r in results],
                "keypoints": settings.keypoints}
        pair_truths = pair_truths if oracle else reader.records(topics.SIM_PAIR_TRUTH)

        def score():  # evaluation: the measured samples joined with the simulator's truth at their pairs
            truth, at_chosen = row_truth.truth_of(results, sources, pair_truths, run.rect)
            diag["plant_height_truth_at_chosen_pair"] = at_chosen
            rows = truth_rows(measured, truth)
            write_truth_csv(out / "truth.csv", rows)
            return rows

        result = run.finish(measured, diag, score if pair_truths else None)
    result.pair_results = results
    return result


class _Recording:
    """rerun recording: the plants' points of every pair, coloured by plant, along the row."""

    def __init__(self, path: Path, rect: Rectifier | None = None):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream("phenorig_row_analysis")
        self.rec.save(str(path))
        self.rec.log("row", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_pair(self, index: int, r: PairResult, offset: float) -> None:
        if r.points is None or not len(r.points):
            return
        self.rec.set_time("pair", sequence=index)
        rng = np.random.default_rng(0)
        palette = rng.integers(40, 255, (max(1, len(r.plants)), 3)).astype(np.uint8)
        self.rec.log("row/plants", self.rr.Points3D(r.points + [offset, 0, 0], colors=palette[r.point_plant],
                                                     radii=0.003))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
