"""The main stem and the organs along it, from the skeleton tree, and their divergence angles and internodes.

The main stem is the tree's longest path from the base. Every side subtree of it that reaches farther than
``min_organ_length_m`` is one organ (a fruit or a branch). An organ's node is where its own axis, extended
back, comes nearest the stem, not where its slices part from the stem's (a fruit rising steeply parts from
the stem higher above its node than one standing out flat). Its direction is its first
``organ_direction_m``, seen along the stem: the part next to the insertion, before a fruit bows, curls or
hangs; the divergence angle turns from one organ's direction to the next about the upward stem. An organ
carved much wider than the median organ is a leaf blade (a cauline leaf beside the branch it subtends, one
node for a hand count) and is not counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .settings import MultiviewSettings
from .skeleton import Tree


@dataclass
class Organ:
    node: int  # the tree node its subtree starts at
    nodes: list  # the subtree's nodes
    position_m: float  # arc length along the stem from its base to the organ's node
    base: np.ndarray  # the organ's node on the stem (m)
    direction: np.ndarray  # unit vector from the stem, perpendicular to it
    length_m: float
    section_m2: float = 0.0  # mean carved cross-section: voxel volume per length


@dataclass
class Stem:
    path: list  # tree nodes from the base up
    points: np.ndarray  # (K, 3) smoothed axis
    arc: np.ndarray  # (K,) arc length from the stem base (m)
    start: int  # index in path where the stem proper starts (above any wide base)

    def tangent(self, s: float, span: float) -> np.ndarray:
        a = self.at(max(s - span / 2, self.arc[0]))
        b = self.at(min(s + span / 2, self.arc[-1]))
        t = b - a
        return t / (np.linalg.norm(t) or 1.0)

    def at(self, s: float) -> np.ndarray:
        return np.array([np.interp(s, self.arc, self.points[:, a]) for a in range(3)])


def main_stem(tree: Tree, settings: MultiviewSettings) -> Stem:
    top = int(np.argmax(tree.distance))
    path = tree.path_to_base(top)
    pts = tree.centroid[path]
    k = max(1, int(round(settings.stem_tangent_m / settings.slice_m / 2)))
    pad = np.concatenate([np.repeat(pts[:1], k, 0), pts, np.repeat(pts[-1:], k, 0)])
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    smooth = np.stack([np.convolve(pad[:, a], kernel, "valid") for a in range(3)], 1)
    smooth[0], smooth[-1] = pts[0], pts[-1]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(smooth, axis=0), axis=1))])
    narrow = tree.radius[path] <= settings.stem_max_radius_m
    start = int(np.argmax(narrow)) if narrow.any() else len(path) - 1  # above the wide run at the base
    return Stem(path, smooth, arc, start)


def _subtree(children: list[list[int]], root: int) -> list[int]:
    out, todo = [], [root]
    while todo:
        n = todo.pop()
        out.append(n)
        todo.extend(children[n])
    return out


def _node_on_stem(stem: Stem, i: int, pts: np.ndarray, span: float, above: float) -> float:
    """Arc length where the line through pts (an organ's first part) passes nearest the stem, searched from
    ``span`` below the stem node i (where the organ's slices part from the stem's) to ``above`` above it."""
    s0 = stem.arc[i]
    if len(pts) < 2:
        return s0
    c = pts.mean(axis=0)
    d = np.linalg.svd(pts - c)[2][0]
    ss = np.linspace(max(stem.arc[0], s0 - span), min(stem.arc[-1], s0 + above), 64)
    axis = np.stack([stem.at(s) for s in ss])
    rel = axis - c
    off = rel - np.outer(rel @ d, d)
    return float(ss[int(np.argmin(np.linalg.norm(off, axis=1)))])


def _organ_roots(tree: Tree, children: list[list[int]], root: int, d0: float, settings: MultiviewSettings) -> list:
    """The organs a side subtree holds: one, unless it forks within ``organ_split_m`` of the stem node (at
    distance d0) into branches each reaching ``min_organ_length_m``: two organs whose nodes lie closer than a
    slice or two, carved touching."""
    n = root
    while tree.distance[n] - d0 <= settings.organ_split_m:
        long = [c for c in children[n]
                if tree.far[_subtree(children, c)].max() - d0 >= settings.min_organ_length_m]
        if len(long) >= 2:
            return [r for c in long for r in _organ_roots(tree, children, c, d0, settings)]
        if len(long) == 0:
            break
        n = long[0]
    return [root]


def _cross_section(tree: Tree, nodes, length: float) -> float:
    """Mean carved cross-section (m2) of the nodes over ``length``: the voxel volume per length."""
    return float(tree.volume[nodes].sum() / max(length, 1e-9))


def find_organs(tree: Tree, stem: Stem, settings: MultiviewSettings) -> list[Organ]:
    """The organs along the stem, from its base up."""
    children = tree.children()
    on_path = set(stem.path)
    organs = []
    for i, n in enumerate(stem.path):
        if i < stem.start:
            continue
        sides = [c for c in children[n] if c not in on_path
                 and tree.far[_subtree(children, c)].max() - tree.distance[n] >= settings.min_organ_length_m]
        for c in [r for c in sides for r in _organ_roots(tree, children, c, tree.distance[n], settings)]:
            nodes = _subtree(children, c)
            length = float(tree.far[nodes].max() - tree.distance[n])
            near = [m for m in nodes if tree.distance[m] - tree.distance[n] <= settings.organ_direction_m] or [c]
            pts = tree.centroid[near]
            s = _node_on_stem(stem, i, pts, settings.organ_direction_m, settings.slice_m)
            base = stem.at(s)
            t = stem.tangent(s, settings.stem_tangent_m)
            v = pts.mean(axis=0) - base
            v = v - (v @ t) * t
            if np.linalg.norm(v) == 0:
                continue
            organs.append(Organ(c, nodes, s, base, v / np.linalg.norm(v), length,
                                _cross_section(tree, nodes, length)))
    if settings.leaf_section > 0 and organs:
        # a leaf blade is carved wider than the fruits and branches, which most organs are
        typical = float(np.median([o.section_m2 for o in organs]))
        organs = [o for o in organs if o.section_m2 <= settings.leaf_section * typical]
    organs.sort(key=lambda o: o.position_m)
    return organs


def divergence_angles(stem: Stem, organs: list[Organ], sense: str = "auto") -> tuple[list[float], str]:
    """Degrees in [0, 360) from each organ to the next about the upward stem, and the sense used."""
    ccw = []
    for a, b in zip(organs, organs[1:]):
        t = stem.tangent((a.position_m + b.position_m) / 2, max(b.position_m - a.position_m, 0.005))
        if t[2] < 0:
            t = -t
        u, w = a.direction - (a.direction @ t) * t, b.direction - (b.direction @ t) * t
        ccw.append(math.degrees(math.atan2(float(np.cross(u, w) @ t), float(u @ w))) % 360.0)
    if sense == "auto":
        sense = "ccw" if not ccw or np.median(ccw) <= 180.0 else "cw"
    if sense not in ("ccw", "cw"):
        raise ValueError(f"multiview.angle_sense: '{sense}' is not auto, ccw or cw")
    return (list(ccw) if sense == "ccw" else [(360.0 - a) % 360.0 for a in ccw]), sense
