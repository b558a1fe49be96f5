"""Scoring a simulated log: the measured traits joined with the simulator's truth, after the measurement.

The measuring path of each kind reads the rig's topics only and hands back,
beside its traits, the evidence scoring needs (which pixels became which
points, the plant mask, each leaf's pixels). This module reads the
simulator's per-pair labels (``/sim/<camera>/labels``) and the log's truth
(``/sim/truth``), and gives truth.csv's rows and the segmentation and leaf
matching diagnostics. Nothing here feeds back into a trait.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from protocol import labels as L
from protocol.shape_traits import CLASSES

from . import cloud, segment
from .results import truth_rows, write_truth_csv


def pack_mask(mask: np.ndarray) -> tuple:
    """A boolean image in an eighth of the bytes, for carrying it from a worker to the scoring step."""
    return np.packbits(mask, axis=None), mask.shape


def unpack_mask(packed: tuple) -> np.ndarray:
    bits, shape = packed
    return np.unpackbits(bits, count=int(np.prod(shape))).reshape(shape).astype(bool)


def _rectified_labels(reader, rect, sequences) -> dict[int, np.ndarray]:
    return {seq: rect.rectify_left_labels(imgs["left_labels"])
            for seq, imgs in reader.sim_images(sequences) if "left_labels" in imgs}


def _finish(out: Path, measured: list, truth: dict) -> list[dict]:
    rows = truth_rows(measured, truth)
    write_truth_csv(Path(out) / "truth.csv", rows)
    return rows


# ---------------------------------------------------------------- turntable

def view_point_labels(view: dict, labels_rect: np.ndarray) -> np.ndarray:
    """Majority simulator label of each of a view's points (its voxels, as ViewProcessor made them)."""
    rows, cols = view["pixels"]
    return cloud.majority_labels(view["voxel"], labels_rect[rows, cols])


def merged_point_labels(view_labels: list[np.ndarray], provenance: dict) -> np.ndarray:
    """Majority label of each point of the merged cloud (merge_views' voxels and filters)."""
    return cloud.majority_labels(provenance["inverse"], np.concatenate(view_labels))[provenance["keep"]]


def match_leaves(point_labels: np.ndarray, members: list[np.ndarray], truth_labels: list[int]) -> dict[int, int]:
    """Measured leaf index -> true leaf label.

    Rule: a measured leaf's label is the majority simulator label of its
    points (leaf labels only); it matches that true leaf if at least half of
    its points carry it. A true leaf claimed by several measured leaves goes to
    the one with the most of its points; the others (fragments) are
    unmatched, i.e. false detections.
    """
    best: dict[int, tuple[int, int]] = {}
    for i, idx in enumerate(members):
        lab = point_labels[idx]
        lab = lab[L.is_leaf(lab)]
        if len(lab) == 0:
            continue
        values, counts = np.unique(lab, return_counts=True)
        j = int(np.argmax(counts))
        if counts[j] * 2 < len(idx) or int(values[j]) not in truth_labels:
            continue
        label = int(values[j])
        if label not in best or counts[j] > best[label][1]:
            best[label] = (i, int(counts[j]))
    return {i: label for label, (i, _) in best.items()}


def turntable_truth(truth: dict, point_labels: np.ndarray | None, details: dict, diagnostics: dict) -> dict:
    """Simulator truth keyed like the measurement (sample -> trait -> value), leaves matched by label."""
    plant = {k: v for k, v in truth.items() if np.isscalar(v)}
    out = {"plant": plant}
    true_leaves = {int(leaf["label"]): leaf for leaf in truth.get("leaves", [])}
    if point_labels is None or not true_leaves or "members" not in details:
        return out
    matches = match_leaves(point_labels, details["members"], list(true_leaves))
    measured = len(details["members"])
    diagnostics["leaf_detection"] = {
        "true_leaves": len(true_leaves), "measured_leaves": measured, "matched": len(matches),
        "recall": len(matches) / len(true_leaves), "precision": len(matches) / measured if measured else float("nan"),
        "matches": {details["names"][i]: lab for i, lab in matches.items()},
    }
    sample_label = {details["names"][i]: lab for i, lab in matches.items()}
    for name, lab in sample_label.items():
        leaf = true_leaves[lab]
        out[name] = {"leaf_area": leaf["area"], "mean_tilt_angle": leaf["tilt"]}
        if "obb_length" in leaf:
            out[name].update(leaf_length=leaf["obb_length"], leaf_width=leaf["obb_width"])
    for sample, a, b in details["internodes"]:
        if a in sample_label and b in sample_label:  # distance along the stem between the two matched leaves' nodes
            ha, hb = true_leaves[sample_label[a]]["attach_height"], true_leaves[sample_label[b]]["attach_height"]
            out[sample] = {"internode_distance": abs(hb - ha)}
    return out


def score_turntable(reader, info, rect, measured: list, details: dict, out: Path, diagnostics: dict) -> list[dict]:
    """truth.csv of a turntable log; per-view segmentation accuracy and leaf detection into ``diagnostics``."""
    views = details["views"]
    labels = _rectified_labels(reader, rect, [v["sequence"] for v in views])
    diagnostics["segmentation_accuracy"] = [segment.accuracy(v["mask"], L.is_plant(labels[v["sequence"]]))
                                            for v in views if v["sequence"] in labels]
    point_labels = None
    if views and all(v["sequence"] in labels for v in views):
        point_labels = merged_point_labels([view_point_labels(v, labels[v["sequence"]]) for v in views],
                                           details["provenance"])
    return _finish(out, measured, turntable_truth(info.sim_truth["traits"], point_labels, details, diagnostics))


# ---------------------------------------------------------------- canopy

def score_canopy(reader, info, rect, measured: list, evidence: list[dict], out: Path,
                 diagnostics: list[dict]) -> list[dict]:
    """truth.csv of a canopy log (the plot's truth for every pair); each pair's segmentation accuracy into its
    diagnostics."""
    labels = _rectified_labels(reader, rect, [e["sequence"] for e in evidence])
    for ev, diag in zip(evidence, diagnostics):
        if ev["mask"] is not None and ev["sequence"] in labels:
            diag["segmentation_accuracy"] = segment.accuracy(unpack_mask(ev["mask"]), L.is_plant(labels[ev["sequence"]]))
    truth = {k: v for k, v in info.sim_truth.get("traits", {}).items() if isinstance(v, (int, float))}
    return _finish(out, measured, {ev["sample"]: truth for ev in evidence})


# ---------------------------------------------------------------- seedling

def match_seedling_leaves(leaves: list[tuple[str, np.ndarray, np.ndarray]], labels_rect: np.ndarray) -> dict[str, int]:
    """Measured leaf name -> index of the simulator's leaf it mostly covers.

    ``leaves``: (name, rows, cols), the largest first. A true leaf goes to the
    largest measured leaf that mostly covers it; a smaller one on the same true
    leaf (a fragment) has no truth.
    """
    out, taken = {}, set()
    for name, rows, cols in leaves:
        lab = labels_rect[rows, cols]
        lab = lab[L.is_leaf(lab)]
        if len(lab) == 0:
            continue
        k = int(np.bincount(lab).argmax()) - L.LEAF_BASE
        if k not in taken:
            taken.add(k)
            out[name] = k
    return out


def seedling_truth(sim_truth: dict, sample: str, matches: dict[str, int]) -> dict[str, dict[str, float]]:
    """Truth keyed like one pair's measurement: the plant, and each matched measured leaf (a shape class as its
    index in leaf_shape.CLASSES)."""
    traits = sim_truth.get("traits", sim_truth)
    out = {f"{sample}/plant": {k: traits[k] for k in ("plant_height", "leaf_area", "leaf_count") if k in traits}}
    if traits.get("shape_class") in CLASSES:
        out[f"{sample}/plant"]["leaf_shape_class"] = CLASSES.index(traits["shape_class"])
    by_index = {leaf["index"]: leaf for leaf in traits.get("leaves", [])}
    for name, k in matches.items():
        if k in by_index:
            leaf = by_index[k]
            out[f"{sample}/{name}"] = {"leaf_area": leaf["leaf_area"], **leaf.get("shape", {})}
            if leaf.get("shape_class") in CLASSES:
                out[f"{sample}/{name}"]["leaf_shape_class"] = CLASSES.index(leaf["shape_class"])
    return out


def score_seedling(reader, info, rect, measured: list, evidence: list[dict], out: Path,
                   diagnostics: dict) -> list[dict]:
    """truth.csv of a seedling log; segmentation accuracy per pair and the leaf matches into ``diagnostics``."""
    labels = _rectified_labels(reader, rect, [e["sequence"] for e in evidence])
    truth: dict = {}
    diagnostics["leaf_matches"] = {}
    for ev in evidence:
        lab = labels.get(ev["sequence"])
        matches = {}
        if lab is not None:
            diagnostics["segmentation_accuracy"].append(segment.accuracy(unpack_mask(ev["mask"]), L.is_plant(lab)))
            matches = match_seedling_leaves(ev["leaves"], lab)
        diagnostics["leaf_matches"][ev["sample"]] = matches
        truth.update(seedling_truth(info.sim_truth, ev["sample"], matches))
    return _finish(out, measured, truth)
