"""Evaluation of a row pass against the simulator's truth: joins measured samples with the truth afterwards.

Nothing here feeds the measurement. A plant is matched to the truth plant whose stem is within 5 cm of its
stem along the row at the pair its traits came from (its height: the pair its height came from, as the wind
moves the top between pairs). A leaf measured from the annotation oracle carries its truth id; a detected
leaf is the leaf of that plant whose collar, projected into the pair's rectified left image, is nearest its
C, within ``LEAF_MATCH_PX`` (the keypoint figures' rule). The keypoint figures score every pair's measured
triplets against the annotated, visible ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from protocol import topics

from .. import cloud
from .keypoints import project_left_camera

LEAF_MATCH_PX = 15.0  # a detection is an annotated leaf when its C lies this close to the annotation's C
PLANT_MATCH_M = 0.05


def read_pair_truths(path: Path) -> dict[int, dict]:
    """The simulator's /sim/pair_truth of every pair, by sequence (empty for a log without it)."""
    from ..logread import LogReader

    return LogReader(path, allow_damaged=True).records(topics.SIM_PAIR_TRUTH)


def truth_plant(pt: dict | None, x_head: float, tol: float = PLANT_MATCH_M) -> dict | None:
    """The front-row truth plant whose stem is nearest ``x_head`` (head frame, along travel), within tol."""
    if not pt:
        return None
    best = min(pt["plants"], key=lambda p: abs(p["position"][0] - pt["travel_m"] - x_head), default=None)
    return best if best is not None and abs(best["position"][0] - pt["travel_m"] - x_head) < tol else None


def collar_pixels(pt: dict, plant: dict, calibration_world_from_left: np.ndarray, rect) -> np.ndarray:
    """Each truth leaf's collar (on the stem's surface) in the rectified left image of that pair."""
    travel = np.array([pt["travel_m"], 0.0, 0.0])
    cam = cloud.transform(np.array([lf["collar"] for lf in plant["leaves"]]) - travel,
                          np.linalg.inv(calibration_world_from_left))
    return project_left_camera(cam, rect)[0]


def truth_leaf(pt: dict | None, plant: dict | None, leaf, rect, tol_px: float = LEAF_MATCH_PX) -> dict | None:
    """The truth leaf a measured leaf is: by the oracle's id, else by its C (see the module docstring)."""
    if not pt:
        return None
    if leaf.ref is not None:
        pid, idx = leaf.ref
        p = next((p for p in pt["plants"] if p["plant_id"] == pid), None)
        return None if p is None else next((lf for lf in p["leaves"] if lf["index"] == idx), None)
    if plant is None or leaf.triplet is None or not plant["leaves"]:
        return None
    uv = collar_pixels(pt, plant, rect.calib.world_from_left, rect)
    d = np.linalg.norm(uv - np.asarray(leaf.triplet.c, float), axis=1)
    j = int(np.argmin(d))
    return plant["leaves"][j] if d[j] <= tol_px else None


def truth_of(results: list, sources: dict, pair_truths: dict, rect) -> tuple[dict, dict]:
    """(sample -> trait -> true value, plant sample -> true height at its chosen pair) of a selected pass."""
    truth, at_chosen = {}, {}
    for name, src in sources.items():
        if src[0] == "plant":
            _, i, k, hj, hq = src
            pv = results[i].plants[k]
            tp = truth_plant(pair_truths.get(results[i].sequence), pv.x_head)
            if tp is None:
                continue
            truth[name] = {t: tp[t] for t in PLANT_TRAITS if t in tp}
            at_chosen[name] = tp["plant_height"]
            th = truth_plant(pair_truths.get(results[hj].sequence), results[hj].plants[hq].x_head)
            if th is not None and th["plant_id"] == tp["plant_id"]:
                truth[name]["plant_height"] = th["plant_height"]
        else:
            _, j, q = src
            leaf = results[j].leaves[q]
            pt = pair_truths.get(results[j].sequence)
            plant = truth_plant(pt, results[j].plants[leaf.plant].x_head) if pt else None
            tl = truth_leaf(pt, plant, leaf, rect)
            if tl is not None:
                truth[name] = {"leaf_angle": tl["leaf_angle_deg"], "node_height": tl["node_height"]}
    return truth, at_chosen


PLANT_TRAITS = ("plant_height", "plant_width", "convex_hull_volume", "surface_area", "stem_diameter")


def match_triplets(detected: list, annotated: list, tol_px: float = LEAF_MATCH_PX) -> list[tuple[int, int]]:
    """(detection, annotation) index pairs, nearest C first, each used once, C within tol_px."""
    if not detected or not annotated:
        return []
    d = np.array([[np.linalg.norm(np.asarray(a.c, float) - b.c) for b in annotated] for a in detected])
    pairs, used_d, used_a = [], set(), set()
    for flat in np.argsort(d, axis=None):
        i, j = divmod(int(flat), len(annotated))
        if d[i, j] > tol_px:
            break
        if i not in used_d and j not in used_a:
            pairs.append((i, j))
            used_d.add(i)
            used_a.add(j)
    return pairs


def annotated_leaves(log: Path, calibration) -> dict[int, tuple[list, list]]:
    """Per pair, by sequence: (the annotated leaves visible in its left image (``AnnotationKeypoints``), the
    other annotated leaves whose collar is in that image: mostly hidden, or with M or S outside it)."""
    from ..logread import LogReader
    from .keypoints import AnnotationKeypoints, PairContext
    from ..stereo import Rectifier

    rect = Rectifier.from_calibration(calibration)
    truths = read_pair_truths(log)
    oracle, every_leaf = AnnotationKeypoints(), AnnotationKeypoints(min_visible=0.0, whole_in_image=False)
    out = {}
    for pair in LogReader(log).pairs():
        if pair.sequence not in truths:
            continue
        left, _ = rect.rectify(pair.left, pair.right)
        ctx = PairContext(pair, rect, left, pair_truth=truths[pair.sequence])
        ann = oracle.triplets(ctx)
        seen = {(round(float(a.c[0]), 3), round(float(a.c[1]), 3)) for a in ann}
        out[pair.sequence] = (ann, [a for a in every_leaf.triplets(ctx)
                                    if (round(float(a.c[0]), 3), round(float(a.c[1]), 3)) not in seen])
    return out


def keypoint_scores(annotated: dict[int, tuple[list, list]], detections: dict[int, list]) -> dict:
    """Recall, precision and pixel errors (C, M, S) of each pair's detected triplets (by sequence) against its
    ``annotated_leaves``. A detection of a leaf that is not visible there is neither right nor wrong: it counts
    in neither figure."""
    n_det = n_ann = n_tp = 0
    errors = []
    for seq, det in detections.items():
        if seq not in annotated:
            continue
        ann, hidden = annotated[seq]
        pairs = match_triplets(det, ann)
        rest = [det[i] for i in range(len(det)) if i not in {i for i, _ in pairs}]
        n_det += len(det) - len(match_triplets(rest, hidden))
        n_ann, n_tp = n_ann + len(ann), n_tp + len(pairs)
        errors += [[float(np.linalg.norm(np.asarray(getattr(det[i], k), float) - getattr(ann[j], k)))
                    for k in "cms"] for i, j in pairs]
    e = np.array(errors).reshape(-1, 3)
    return {"detections": n_det, "annotated": n_ann, "matched": n_tp,
            "recall": n_tp / n_ann if n_ann else float("nan"), "precision": n_tp / n_det if n_det else float("nan"),
            "pe_px": e.mean(axis=0).tolist() if len(e) else [float("nan")] * 3}
