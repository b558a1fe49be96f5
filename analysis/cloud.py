"""Point cloud steps between a disparity map and the traits: reprojection, filters, clusters, planes, PLY.

Points are float64 ``Nx3`` arrays in metres, colours optional ``Nx3`` uint8.
Everything is vectorised (numpy / scipy); nothing loops over points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def reproject(disparity: np.ndarray, Q: np.ndarray, mask: np.ndarray | None = None):
    """3D points (rectified left camera frame) of the valid pixels of a disparity map.

    Same arithmetic as ``cv2.reprojectImageTo3D`` (``[X Y Z W] = Q [col row d 1]``),
    but only on pixels whose disparity is finite and > 0, inside ``mask`` if
    given, and in front of the camera (Z > 0). Returns ``(points, (rows, cols))``
    so callers can pick the colour or label of each point.
    """
    disparity, Q = _check_map(disparity, Q)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(disparity) & (disparity > 0)
    if mask is not None:
        if mask.shape != disparity.shape:
            raise ValueError(f"mask shape {mask.shape} differs from disparity shape {disparity.shape}")
        valid &= mask.astype(bool)
    rows, cols = np.nonzero(valid)
    points = _apply_q(Q, cols.astype(np.float64), rows.astype(np.float64), disparity[rows, cols].astype(np.float64))
    front = np.isfinite(points).all(axis=1) & (points[:, 2] > 0)
    return points[front], (rows[front], cols[front])


def reproject_map(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``reproject`` as an HxWx3 map of points, NaN where there is no point (for per-pixel steps)."""
    disparity, Q = _check_map(disparity, Q)
    h, w = disparity.shape
    with np.errstate(invalid="ignore"):
        d = np.where(np.isfinite(disparity) & (disparity > 0), disparity, np.nan).astype(np.float64)
    points = _apply_q(Q, np.arange(w, dtype=np.float64)[None, :], np.arange(h, dtype=np.float64)[:, None], d)
    points[~(points[..., 2] > 0)] = np.nan  # behind the camera, or no disparity
    return points


def _check_map(disparity, Q):
    disparity = np.asarray(disparity)
    if disparity.ndim != 2:
        raise ValueError(f"disparity must be a 2D map, got shape {disparity.shape}")
    Q = np.asarray(Q, dtype=np.float64)
    if Q.shape != (4, 4):
        raise ValueError(f"Q must be 4x4, got shape {Q.shape}")
    return disparity, Q


def _apply_q(Q: np.ndarray, col, row, d) -> np.ndarray:
    """[X Y Z] / W of Q [col row d 1], one component at a time (a (N, 4) @ Q.T product is 10x slower)."""
    def comp(i):
        return Q[i, 0] * col + Q[i, 1] * row + Q[i, 2] * d + Q[i, 3]

    with np.errstate(divide="ignore", invalid="ignore"):
        w = 1.0 / comp(3)
        return np.stack([comp(0) * w, comp(1) * w, comp(2) * w], axis=-1)


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid (or affine) transform to Nx3 points."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform must be 4x4, got shape {T.shape}")
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def depth_range_filter(points: np.ndarray, zmin: float, zmax: float) -> np.ndarray:
    """Mask of camera-frame points whose depth z is in [zmin, zmax] (drops background and near junk)."""
    z = points[:, 2]
    return (z >= zmin) & (z <= zmax)


def voxel_index(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Index of each point's voxel in a grid of ``voxel_size``: 0 .. occupied voxels - 1, in sorted key order."""
    keys = np.floor(np.asarray(points, dtype=np.float64) / voxel_size).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    if np.prod(dims.astype(np.float64)) < 2**62:
        _, inverse = np.unique(np.ravel_multi_index(keys.T, dims), return_inverse=True)
    else:  # a huge sparse extent: fall back to row-wise unique
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
    return inverse.ravel()


def voxel_downsample(points: np.ndarray, voxel_size: float, colors: np.ndarray | None = None,
                     inverse: np.ndarray | None = None):
    """Centroid (and mean colour) of the points in each occupied voxel of a grid of ``voxel_size``.

    Returns ``(points, colors)``; ``colors`` is None when none were given.
    Voxel order follows the sorted voxel keys, so the result is deterministic.
    ``inverse``: the points' ``voxel_index`` if the caller has it already.
    """
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return points.reshape(0, 3), (None if colors is None else np.zeros((0, 3), np.uint8))
    inverse = voxel_index(points, voxel_size) if inverse is None else inverse
    counts = np.bincount(inverse)

    def mean_per_voxel(values):
        return np.stack([np.bincount(inverse, weights=values[:, i]) for i in range(3)], axis=1) / counts[:, None]

    centroids = mean_per_voxel(points)
    if colors is None:
        return centroids, None
    mean_colors = np.clip(np.rint(mean_per_voxel(np.asarray(colors, dtype=np.float64))), 0, 255).astype(np.uint8)
    return centroids, mean_colors


def statistical_outlier_mask(points: np.ndarray, k: int = 50, std_ratio: float = 1.0) -> np.ndarray:
    """Mask of points kept by PCL-style statistical outlier removal.

    For each point, the mean distance to its ``k`` nearest neighbours (itself
    excluded); a point is kept when that mean is at most
    ``mean + std_ratio * std`` over the cloud. Isolated stereo speckle has
    large mean distances and goes; the surface stays.
    """
    n = len(points)
    k = min(k, n - 1)
    if k < 1:
        return np.ones(n, dtype=bool)
    dist, _ = cKDTree(points).query(points, k=k + 1, workers=2)
    mean_dist = dist[:, 1:].mean(axis=1)  # column 0 is the point itself
    limit = mean_dist.mean() + std_ratio * mean_dist.std(ddof=1)
    return mean_dist <= limit


def euclidean_clusters(points: np.ndarray, tolerance: float, min_size: int = 10) -> np.ndarray:
    """Label of each point's Euclidean cluster (points linked by gaps <= ``tolerance``).

    Labels are 0, 1, ... ordered by cluster size, largest first (ties: the
    cluster holding the lower point index first); points in clusters smaller
    than ``min_size`` get -1.
    """
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_components, component = connected_components(graph, directed=False)
    sizes = np.bincount(component, minlength=n_components)
    by_size = np.argsort(-sizes, kind="stable")
    rank = np.empty(n_components, dtype=np.int64)
    rank[by_size] = np.arange(n_components)
    labels = rank[component]
    labels[sizes[component] < min_size] = -1
    return labels


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float,
    iterations: int = 1000,
    max_tilt_deg: float | None = None,
    axis=(0.0, 0.0, 1.0),
    rng=None,
):
    """RANSAC plane ``normal . x + d = 0``: returns ``(normal, d, inlier_mask)``.

    Hypotheses (three random points each) are scored in batches as one matrix
    product. With ``max_tilt_deg`` only planes whose normal is within that
    angle of ``axis`` count (a ground plane: within 20 deg of vertical, so a
    large wall or leaf cannot win). The best hypothesis is refined by a least
    squares refits to its inliers. The normal is oriented so that ``normal . axis >= 0``.
    ``rng`` is a numpy Generator or a seed.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 3:
        raise ValueError(f"a plane needs at least 3 points, got {n}")
    rng = np.random.default_rng(rng)
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    min_cos = None if max_tilt_deg is None else np.cos(np.radians(max_tilt_deg))

    def allowed(normals):
        return np.ones(len(normals), bool) if min_cos is None else np.abs(normals @ axis) >= min_cos

    best_count, best_normal, best_d = -1, None, None
    batch = int(np.clip(4_000_000 // n, 1, iterations))
    for start in range(0, iterations, batch):
        idx = rng.integers(0, n, size=(min(batch, iterations - start), 3))
        p0, p1, p2 = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
        normals = np.cross(p1 - p0, p2 - p0)
        norms = np.linalg.norm(normals, axis=1)
        ok = norms > 1e-12  # drop repeated or collinear samples
        normals = normals[ok] / norms[ok, None]
        p0 = p0[ok]
        ok = allowed(normals)
        normals, p0 = normals[ok], p0[ok]
        if len(normals) == 0:
            continue
        offsets = -np.einsum("ij,ij->i", normals, p0)
        counts = (np.abs(points @ normals.T + offsets) <= threshold).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best_count, best_normal, best_d = int(counts[j]), normals[j], float(offsets[j])
    if best_normal is None:
        where = "" if min_cos is None else f" within {max_tilt_deg} deg of {axis.tolist()}"
        raise ValueError(f"RANSAC found no plane hypothesis{where}")

    inliers = np.abs(points @ best_normal + best_d) <= threshold
    for _ in range(2):  # least squares refit to the inliers: a sampled triple is never the best plane
        centroid = points[inliers].mean(axis=0)
        _, eigenvectors = np.linalg.eigh(np.cov((points[inliers] - centroid).T))
        refined_normal = eigenvectors[:, 0]
        if not allowed(refined_normal[None])[0]:
            break
        best_normal, best_d = refined_normal, -float(refined_normal @ centroid)
        inliers = np.abs(points @ best_normal + best_d) <= threshold
    if best_normal @ axis < 0:
        best_normal, best_d = -best_normal, -best_d
    return best_normal, best_d, inliers


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY: ``x y z`` float32 and, with colours, ``red green blue`` uchar."""
    points = np.asarray(points)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        if len(colors) != len(points):
            raise ValueError(f"{len(colors)} colours for {len(points)} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertex = np.empty(len(points), dtype=fields)
    for i, name in enumerate("xyz"):
        vertex[name] = points[:, i]
    if colors is not None:
        for i, name in enumerate(("red", "green", "blue")):
            vertex[name] = colors[:, i]
    types = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property {types[t]} {name}" for name, t in fields]
    header += ["end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vertex.tobytes())


def voxel_labels(points: np.ndarray, voxel_size: float, labels: np.ndarray) -> np.ndarray:
    """Majority label per occupied voxel, in the voxel order of ``voxel_downsample`` (same points, same size)."""
    points = np.asarray(points, dtype=np.float64)
    labels = np.asarray(labels).astype(np.int64).ravel()
    if len(points) == 0:
        return np.zeros(0, np.int64)
    return majority_labels(voxel_index(points, voxel_size), labels)


def majority_labels(inverse: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Most frequent label per group, groups numbered 0.. by ``inverse`` (as voxel_index numbers voxels)."""
    inverse = np.asarray(inverse, np.int64).ravel()
    labels = np.asarray(labels).astype(np.int64).ravel()
    if len(inverse) == 0:
        return np.zeros(0, np.int64)
    n_labels = int(labels.max()) + 1
    combo, counts = np.unique(inverse * n_labels + labels, return_counts=True)
    voxel, label = combo // n_labels, combo % n_labels
    order = np.lexsort((-counts, voxel))  # per voxel, the most frequent label first
    first = np.ones(len(order), bool)
    first[1:] = voxel[order][1:] != voxel[order][:-1]
    out = np.empty(int(inverse.max()) + 1, np.int64)
    out[voxel[order][first]] = label[order][first]
    return out


def target_normals_of(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals from the smallest-eigenvalue direction of each point's k neighbours."""
    _, idx = cKDTree(points).query(points, k=min(k, len(points)), workers=2)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    return np.linalg.eigh(cov)[1][:, :, 0]


def _rigid_step(src: np.ndarray, dst: np.ndarray, normals: np.ndarray | None, turntable: bool = False) -> np.ndarray:
    """4x4 rigid transform that best moves src onto dst (point-to-plane when normals are given, else Kabsch).

    ``turntable``: only a rotation about z and a horizontal shift (point-to-plane only).
    """
    T = np.eye(4)
    if turntable:
        A = np.column_stack([np.cross(src, normals)[:, 2], normals[:, 0], normals[:, 1]])
        b = np.einsum("ij,ij->i", dst - src, normals)
        x = np.linalg.solve(A.T @ A + 1e-12 * np.eye(3), A.T @ b)
        c, s = np.cos(x[0]), np.sin(x[0])
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = x[1:]
        return T
    if normals is None:
        cs, cd = src.mean(axis=0), dst.mean(axis=0)
        U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
        S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ S @ U.T
        T[:3, :3], T[:3, 3] = R, cd - R @ cs
        return T
    # linearised point-to-plane: minimise sum ((R src + t - dst) . n)^2 with R ~ I + [w]x
    A = np.hstack([np.cross(src, normals), normals])
    b = np.einsum("ij,ij->i", dst - src, normals)
    x, *_ = np.linalg.lstsq(A.T @ A + 1e-12 * np.eye(6), A.T @ b, rcond=None)
    w, t = x[:3], x[3:]
    angle = np.linalg.norm(w)
    if angle > 0:
        k = w / angle
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T[:3, 3] = t
    return T


def icp(source: np.ndarray, target: np.ndarray, max_distance: float = 0.025, iterations: int = 1000,
        point_to_plane: bool = True, trim_sigma: float = 2.5, tolerance: float = 1e-6,
        initial: np.ndarray | None = None, turntable: bool = False, target_tree: cKDTree | None = None,
        target_normals: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Rigid transform (4x4) that moves ``source`` onto ``target``, by iterative closest points.

    Paper 004's settings are the defaults: correspondences farther than
    ``max_distance`` (25 mm) are ignored, at most ``iterations`` (1000)
    rounds, and outlier rejection: of the pairs left, those beyond
    ``trim_sigma`` robust sigmas of the residual median are dropped each
    round (a partial overlap, as between two turntable views, leaves many
    points with no true partner; they must not pull). Point-to-plane (the
    target's local normals) converges in far fewer rounds on surfaces than
    point-to-point. Stops when a round moves the source by less than
    ``tolerance`` (m, rms). Returns ``(T, info)`` with ``info`` holding
    ``iterations``, ``pairs`` (correspondences in the last round) and
    ``rms`` (their residual, m). ``turntable``: solve only for what a
    turntable gets wrong, a rotation about its (z) axis and a shift of that
    axis (3 degrees of freedom, point-to-plane): fewer unknowns, less drift
    on partially overlapping views. ``target_tree`` and ``target_normals``
    (from ``target_normals_of``) may be passed in when one target serves
    several calls.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if len(source) < 6 or len(target) < 6:
        raise ValueError(f"icp needs at least 6 points on each side, got {len(source)} and {len(target)}")
    tree = target_tree if target_tree is not None else cKDTree(target)
    normals = None
    if point_to_plane or turntable:
        normals = target_normals if target_normals is not None else target_normals_of(target)
    T = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64).copy()
    info = {"iterations": 0, "pairs": 0, "rms": float("nan")}
    for it in range(1, iterations + 1):
        moved = transform(source, T)
        dist, idx = tree.query(moved, distance_upper_bound=max_distance, workers=2)
        ok = np.isfinite(dist)
        if ok.sum() < 6:
            break
        d = dist[ok]
        med = np.median(d)
        ok[ok] = d <= med + trim_sigma * 1.4826 * np.median(np.abs(d - med)) + 1e-9
        src, dst = moved[ok], target[idx[ok]]
        step = _rigid_step(src, dst, None if normals is None else normals[idx[ok]], turntable)
        T = step @ T
        shift = np.sqrt(np.mean(np.sum((transform(src, step) - src) ** 2, axis=1)))
        info = {"iterations": it, "pairs": int(ok.sum()), "rms": float(np.sqrt(np.mean(np.sum((src - dst) ** 2, axis=1))))}
        if shift < tolerance:
            break
    return T, info


def alignment_error(source: np.ndarray, target: np.ndarray | cKDTree, cap: float) -> float:
    """Mean distance (m) from each source point to its nearest target point, capped at ``cap``.

    A registration score that counts both how close the overlapping parts are
    and how much overlaps (a point with no partner costs ``cap``).
    """
    tree = target if isinstance(target, cKDTree) else cKDTree(np.asarray(target, dtype=np.float64))
    dist, _ = tree.query(np.asarray(source, dtype=np.float64), distance_upper_bound=cap, workers=2)
    return float(np.mean(np.minimum(dist, cap)))
