"""The carved voxels as a tree: slices of geodesic distance from the plant's lowest voxel, each slice's
connected parts one node, each node's parent the node its shortest path to the base comes through.

Geodesic slices follow a stem or a fruit whatever its direction or thickness, and a branching shows as one
slice's part splitting into two, so the tree needs no thinning of the voxels. Parts the carving left apart
from the plant (a fruit whose thin stalk the masks missed) are bridged to the nearest carved voxel when the
gap is short.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                     if (i, j, k) > (0, 0, 0)])  # half of the 26 neighbours: each edge once


@dataclass
class Tree:
    centroid: np.ndarray  # (M, 3) m, per node
    distance: np.ndarray  # (M,) geodesic distance of the node's voxels from the base, mean (m)
    far: np.ndarray  # (M,) the largest geodesic distance of its voxels (m)
    radius: np.ndarray  # (M,) its cross-section's equivalent radius: sqrt(voxel volume / slice / pi) (m)
    parent: np.ndarray  # (M,) parent node, -1 at the base
    node: np.ndarray  # (N,) the node of each kept voxel
    points: np.ndarray  # (N, 3) the kept voxels' centres (m)
    volume: np.ndarray | None = None  # (M,) the node's voxel volume (m3)

    def children(self) -> list[list[int]]:
        out: list[list[int]] = [[] for _ in range(len(self.parent))]
        for i, p in enumerate(self.parent):
            if p >= 0:
                out[p].append(i)
        return out

    def path_to_base(self, node: int) -> list[int]:
        path = [node]
        while self.parent[path[-1]] >= 0:
            path.append(int(self.parent[path[-1]]))
        return path[::-1]


def _labels(idx: np.ndarray) -> np.ndarray:
    """26-connected component of each voxel."""
    lo = idx.min(axis=0)
    grid = np.zeros(idx.max(axis=0) - lo + 1, bool)
    grid[tuple((idx - lo).T)] = True
    lab, _ = ndimage.label(grid, np.ones((3, 3, 3), bool))
    return lab[tuple((idx - lo).T)]


def _graph(idx: np.ndarray, size: float) -> sparse.csr_matrix:
    """Each voxel joined to its 26 neighbours, weighted by the distance between their centres."""
    lo = idx.min(axis=0)
    dims = idx.max(axis=0) - lo + 3
    key = lambda a: np.ravel_multi_index(tuple((a - lo + 1).T), dims)
    keys = key(idx)
    order = np.argsort(keys)
    rows, cols, w = [], [], []
    for off in _OFFSETS:
        k = key(idx + off)
        pos = np.clip(np.searchsorted(keys, k, sorter=order), 0, len(keys) - 1)
        hit = keys[order[pos]] == k
        rows.append(np.nonzero(hit)[0])
        cols.append(order[pos[hit]])
        w.append(np.full(int(hit.sum()), size * float(np.linalg.norm(off))))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    n = len(idx)
    return sparse.coo_matrix((ww, (r, c)), shape=(n, n)).tocsr()


def build(idx: np.ndarray, origin: np.ndarray, size: float, slice_m: float, min_component: int,
          bridge_m: float) -> Tree:
    """The tree of the carved voxels (integer indices ``idx`` of edge ``size`` from ``origin``)."""
    if len(idx) == 0:
        raise ValueError("nothing carved")
    labels = _labels(idx)
    counts = np.bincount(labels)
    big = counts[labels] >= min_component
    idx, labels = idx[big], labels[big]
    if len(idx) == 0:
        raise ValueError("no carved part is large enough")
    points = origin + (idx + 0.5) * size
    base = int(np.argmin(points[:, 2]))
    g = _graph(idx, size).tolil()
    # bridge each part apart from the base's to its nearest voxel of the base's part, where close enough
    main = labels == labels[base]
    tree = cKDTree(points[main])
    main_ids = np.nonzero(main)[0]
    for lab in np.unique(labels[~main]):
        members = np.nonzero(labels == lab)[0]
        d, j = tree.query(points[members])
        k = int(np.argmin(d))
        if d[k] <= bridge_m:
            g[members[k], main_ids[j[k]]] = max(float(d[k]), size)
    g = g.tocsr()
    dist, pred = csgraph.dijkstra(g, directed=False, indices=base, return_predecessors=True)
    reached = np.isfinite(dist)
    keep_ids = np.nonzero(reached)[0]
    remap = -np.ones(len(idx), np.int64)
    remap[keep_ids] = np.arange(len(keep_ids))
    points, dist, pred = points[keep_ids], dist[keep_ids], pred[keep_ids]
    pred = np.where(pred >= 0, remap[np.maximum(pred, 0)], -1)
    sub = g[keep_ids][:, keep_ids].tocoo()
    band = np.floor(dist / slice_m).astype(np.int64)
    same = band[sub.row] == band[sub.col]
    n = len(points)
    within = sparse.coo_matrix((np.ones(int(same.sum())), (sub.row[same], sub.col[same])), shape=(n, n))
    _, node = csgraph.connected_components(within, directed=False)
    m = int(node.max()) + 1
    cnt = np.bincount(node, minlength=m).astype(float)
    centroid = np.stack([np.bincount(node, points[:, a], m) / cnt for a in range(3)], 1)
    mean_d = np.bincount(node, dist, m) / cnt
    far = np.full(m, -np.inf)
    np.maximum.at(far, node, dist)
    radius = np.sqrt(cnt * size ** 3 / slice_m / np.pi)
    nearest = np.full(m, np.inf)
    np.minimum.at(nearest, node, dist)
    first = np.zeros(m, np.int64)
    is_first = dist == nearest[node]
    first[node[is_first]] = np.nonzero(is_first)[0]
    parent = np.where(pred[first] >= 0, node[np.maximum(pred[first], 0)], -1)
    parent[parent == np.arange(m)] = -1
    return Tree(centroid, mean_d, far, radius, parent, node, points, cnt * size ** 3)
