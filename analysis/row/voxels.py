"""Steps on a pair's voxel cloud: the top blades' ownership, the outlier filter's regrowth and loose pieces,
voxels and their normals, and the stem's geometry above the ground."""

from __future__ import annotations


import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree


from .. import cloud
from . import geometry
from .settings import RowSettings


def claim_tops(V: np.ndarray, ground: geometry.GroundPlane, stems: list[geometry.Line3D], vox_top: np.ndarray,
               s: RowSettings, tree: cKDTree | None = None, loose: np.ndarray | None = None) -> None:
    """Give each plant's top blade (in place, in ``vox_top``: plant of each voxel, -1 none) to the plant whose
    stem it comes from.

    The top is the arch of a blade that often stands over a neighbour's stem, where shortest paths through
    the cloud hand it to the neighbour. From the highest voxel the blade is followed down both ways in its
    vertical plane (``geometry.trace_leaf``): one end is the tip, hanging free; the other comes down onto its
    stem at a collar. When exactly one way meets a stem line (below the top, with the cloud going on down
    the stem there: ``_stem_below``), that plant owns the voxels along both ways. Plants are settled highest
    top first; a plant whose top was taken away is looked at again with its next highest voxel. A ``loose``
    top (a piece the outlier filter rejected, apart from its plant because the blade's middle is hidden) is
    followed over longer hidden stretches (``top_loose_gap_m``), and only the piece is claimed: its way
    crosses space where other plants' leaves may be. ``tree``: a cKDTree of V, if the caller has one."""
    hgt = ground.height(V)
    tree = tree if tree is not None else cKDTree(V)
    done = np.zeros(len(V), bool)  # voxels of blades already followed
    settled: set[int] = set()
    for _ in range(s.top_max_blades_per_plant * len(stems)):
        if len(settled) == len(stems):
            return
        cand = np.flatnonzero(((vox_top >= 0) | s.top_unassigned) & ~done & ~np.isin(vox_top, list(settled)))
        if not len(cand):
            return
        top = cand[np.argmax(hgt[cand])]
        k = int(vox_top[top])
        top_is_loose = loose is not None and bool(loose[top])
        owner, blade = _top_owner(V, hgt, tree, top, ground, stems, s,
                                  s.top_loose_gap_m if top_is_loose else s.trace_max_gap_m)
        blade = blade[~done[blade]]
        if top_is_loose:  # its way to the stem crossed hidden space: claim the piece only
            blade = blade[loose[blade]]
        done[blade] = True
        if owner is None:
            if k >= 0:
                settled.add(k)
            continue
        vox_top[blade] = owner
        settled.add(owner)


def _top_owner(V, hgt, tree, top: int, ground: geometry.GroundPlane, stems, s: RowSettings,
               max_gap: float) -> tuple[int | None, np.ndarray]:
    """(the one stem the blade through voxel ``top`` comes down onto, or None; the blade's voxels)."""
    up = ground.normal
    near = V[tree.query_ball_point(V[top], 0.04)]
    flat = near - np.outer((near - V[top]) @ up, up)  # the blade's horizontal direction at its arch
    if len(flat) < 5:
        return None, np.array([top])
    _, sv, vt = np.linalg.svd(flat - flat.mean(axis=0), full_matrices=False)
    along = vt[0] - (vt[0] @ up) * up
    if sv[0] < 0.01 or np.linalg.norm(along) < 0.5:  # no horizontal extent: a stem's end, not a blade's arch
        return None, np.array([top])
    along /= np.linalg.norm(along)
    lateral = np.cross(up, along)
    paths = [geometry.trace_leaf(V, V[top], sign * along, lateral, slab=s.trace_slab_m, max_gap=max_gap)
             for sign in (1.0, -1.0)]
    owners = set()
    for path in paths:  # the first stem line the blade comes down onto (it may run on over crossing leaves)
        h = ground.height(path)
        for q in np.flatnonzero((hgt[top] - h >= s.top_min_drop_m) & (h >= s.top_collar_min_share * hgt[top])):
            hits = [j for j, ln in enumerate(stems)
                    if np.linalg.norm((path[q] - geometry.stem_point_at(ln, ground, float(h[q])))[:2]) < s.top_end_stem_m
                    and _stem_below(V, hgt, ln, ground, float(h[q]), s.top_end_stem_m)]
            if hits:
                owners.add(hits[0])
                break
    blade = np.unique(np.concatenate([*tree.query_ball_point(np.vstack(paths), s.trace_claim_m), [top]]))
    return (owners.pop() if len(owners) == 1 else None), blade.astype(int)


def height_cut_at_sides(hgt: np.ndarray, rows: np.ndarray, cols: np.ndarray, first_col: int, last_col: int,
                        top_row: int, above_cut_m: float) -> float | None:
    """A plant's height (5 extreme points skipped, as geometry.plant_height) from a view that cuts it only at the
    image's sides (columns at or beyond first_col / last_col), when its top stands more than above_cut_m over
    every cut pixel: a blade leaving the side would have to climb that far out of view to be higher. None if
    the image's top edge (rows at or above top_row) cuts it, or its top is nearer the cut (or above_cut_m < 0).

    Off-centre views see a plant's top from other sides; most of them cut off a leaf at the side, and
    without them a top hidden in the one or two whole views would be lost."""
    if above_cut_m < 0 or rows.min() <= top_row:
        return None
    cut = (cols <= first_col) | (cols >= last_col)
    top = geometry.trimmed_range(hgt, 5)[1]
    return top if not cut.any() or top - hgt[cut].max() > above_cut_m else None


def _stem_below(V, hgt, ln: geometry.Line3D, ground: geometry.GroundPlane, h: float, radius: float) -> bool:
    """Whether the cloud goes on down the stem line below height h (a collar), not empty air over a lower plant."""
    band = np.flatnonzero((hgt > h - 0.10) & (hgt < h - 0.02))
    if not len(band):
        return False
    off = V[band] - geometry.stem_point_at(ln, ground, 0.0)
    radial = off - np.outer(off @ ln.direction, ln.direction)
    return int((np.linalg.norm(radial, axis=1) < radius).sum()) >= 5


def stem_foot(stem: geometry.Line3D, ground: geometry.GroundPlane) -> np.ndarray:
    return geometry.stem_point_at(stem, ground, 0.0)


def regrow(V: np.ndarray, keep: np.ndarray, radius: float, steps: int) -> np.ndarray:
    """The kept mask grown back over rejected voxels within radius of a kept one, up to steps times.

    The statistical outlier filter (paper 001: 50 neighbours, 1 sigma) rejects what is sparse: SGBM strays, but
    also the thin, upright leaf tips at the top of a plant, whose 1 cm voxels form a chain one voxel wide. Those
    continue the kept blade voxel by voxel; a stray floats clear of it and stays out.
    """
    keep = np.asarray(keep, bool).copy()
    out = np.flatnonzero(~keep)
    if not len(out) or not keep.any() or steps <= 0:
        return keep
    near = cKDTree(V[out]).sparse_distance_matrix(cKDTree(V), radius, output_type="coo_matrix")
    adj = coo_matrix((np.ones(len(near.row)), (near.row, near.col)), shape=(len(out), len(V))).tocsr()
    for _ in range(steps):
        back = (adj @ keep.astype(float) > 0) & ~keep[out]
        if not back.any():
            break
        keep[out[back]] = True
    return keep


def rejected_pieces(V: np.ndarray, keep: np.ndarray, link: float, min_voxels: int, gap: float) -> np.ndarray:
    """Rejected voxels in pieces (linked at ``link``) of at least ``min_voxels`` that come within ``gap``
    of a kept voxel.

    A leaf's top stretch whose middle hides behind another blade is a chain of voxels the outlier filter
    rejects whole (its 50 neighbours reach far along the chain) and regrow cannot reach across the gap.
    SGBM's strays come in small clumps; a long chain next to the plant is leaf.
    """
    out = np.flatnonzero(~keep)
    back = np.zeros(len(V), bool)
    if not len(out) or not keep.any():
        return back
    comp = cloud.euclidean_clusters(V[out], link, min_size=min_voxels)
    cand = comp >= 0
    if not cand.any():
        return back
    d, _ = cKDTree(V[keep]).query(V[out[cand]], distance_upper_bound=gap)
    near = np.unique(comp[cand][np.isfinite(d)])
    back[out[np.isin(comp, near)]] = True
    return back


def voxel_normals(V: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normal of each point: the least-variance axis of its k nearest neighbours."""
    k = min(k, len(V))
    _, idx = cKDTree(V).query(V, k=k)
    nb = V[idx] - V[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vecs[:, :, 0]


def voxelize(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(voxel of each point, voxel centroids): cloud.voxel_downsample's grid, keeping the point-to-voxel map."""
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    _, inverse = np.unique(np.ravel_multi_index(keys.T, dims), return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)
    cent = np.stack([np.bincount(inverse, weights=points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    return inverse, cent


def segment_points(P: np.ndarray, a, b, t0: float, t1: float, band: int):
    """Finite points of the pixels within ``band`` px of the image segment a->b, between t0 and t1 of it,
    their t and their pixel (u, v)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = np.linalg.norm(b - a)
    if length < 2:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2))
    d = (b - a) / length
    n = np.array([-d[1], d[0]])
    ts = np.arange(t0 * length, t1 * length + 1e-9, 0.5)
    offs = np.arange(-band, band + 0.5, 1.0)
    uv = a + ts[:, None, None] * d + offs[None, :, None] * n
    ui = np.rint(uv.reshape(-1, 2)).astype(int)
    h, w = P.shape[:2]
    ok = (ui[:, 0] >= 0) & (ui[:, 0] < w) & (ui[:, 1] >= 0) & (ui[:, 1] < h)
    ui = ui[ok]
    tt = np.repeat(ts / length, len(offs))[ok]
    flat = ui[:, 1] * w + ui[:, 0]
    flat, first = np.unique(flat, return_index=True)
    pts = P.reshape(-1, 3)[flat]
    good = np.isfinite(pts[:, 0])
    uv = np.stack([flat % w, flat // w], -1).astype(float)
    return pts[good], tt[first][good], uv[good]


