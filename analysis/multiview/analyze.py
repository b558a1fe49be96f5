"""The multiview analysis: the plant carved from its views, its main stem and the organs along it.

Per log: every view once with its own pose and plant mask (views), the visual hull of the masks in the
workspace box (carve), the hull's geodesic skeleton tree (skeleton), the main stem and its organs (organs),
then, in stem order from the base, each organ's divergence angle and internode distance from the one
below, and the plant's height, beside the turntable's plant and leaf traits of the carved plant
(plant_traits). Why carving and not stereo: the plant's stems and fruits are 1-2 mm thin
against dark cloth, where block matching between views 6 deg apart finds little texture, while each
silhouette holds them sharply; the views all round constrain a thin part from every side.
"""

from __future__ import annotations

import colorsys
import json
import time
from pathlib import Path

import numpy as np

from .. import cloud, traits
from ..logread import LogError, LogReader
from ..results import Result, tick
from . import organs as organs_mod
from . import plant_traits, skeleton
from .carve import carve, coarse_grid
from .settings import MultiviewSettings
from .views import read_views

METHOD = "space carving of the plant masks, geodesic skeleton"


def check_settings(settings: MultiviewSettings) -> None:
    """A LogError naming the first setting that cannot work."""
    if settings.angle_sense not in ("auto", "ccw", "cw"):
        raise LogError(f"multiview.angle_sense: '{settings.angle_sense}' is not auto, ccw or cw")
    for name in ("voxel_m", "slice_m", "box_radius_m", "box_height_m"):
        if not getattr(settings, name) > 0:
            raise LogError(f"multiview.{name} must be above 0, got {getattr(settings, name)}")
    if not settings.coarse_voxel_m >= settings.voxel_m:
        raise LogError(f"multiview.coarse_voxel_m ({settings.coarse_voxel_m}) must be at least voxel_m "
                       f"({settings.voxel_m})")
    for name in ("tolerance_px", "max_misses", "min_views", "min_component_voxels", "bridge_m", "min_organ_length_m",
                 "stem_max_radius_m", "organ_split_m", "organ_direction_m", "stem_tangent_m", "leaf_section"):
        if not getattr(settings, name) >= 0:
            raise LogError(f"multiview.{name} must be at least 0, got {getattr(settings, name)}")
    if settings.box_m is not None:
        _set_box(settings)  # before the views are read and segmented


def _set_box(settings: MultiviewSettings) -> tuple:
    box = tuple(float(v) for v in settings.box_m)
    if len(box) != 6 or not all(box[i] < box[i + 1] for i in (0, 2, 4)):
        raise LogError(f"multiview.box_m: {list(box)} is not x0, x1, y0, y1, z0, z1 with each low < high")
    try:
        coarse_grid(box, settings.voxel_m, settings.coarse_voxel_m)
    except ValueError as e:
        raise LogError(f"multiview.box_m / coarse_voxel_m: {e}") from None
    return box


def workspace_box(info, views, settings: MultiviewSettings) -> tuple:
    """The box to carve: the setting, else the log's recorded workspace, else one about the cameras' centre."""
    if settings.box_m is not None:
        return _set_box(settings)
    recorded = info.session.get("workspace_m")
    if recorded:
        try:
            box = tuple(float(v) for v in json.loads(recorded))
            if len(box) == 6:
                return box
        except (ValueError, TypeError):
            pass
    c = np.mean([v.world_from_camera[:3, 3] for v in views], axis=0)
    r, h = settings.box_radius_m, settings.box_height_m
    return (c[0] - r, c[0] + r, c[1] - r, c[1] + r, c[2] - h / 2, c[2] + h / 2)


def measure(views, box, settings: MultiviewSettings, timings: dict | None = None, diag: dict | None = None):
    """(traits, details) of the views: carve, skeleton, stem, organs. details holds the carved points, the
    tree, the stem and the organs (for the cloud, the recording and tests)."""
    timings = {} if timings is None else timings
    diag = {} if diag is None else diag
    t = time.perf_counter()
    try:
        idx, origin, size = carve(views, box, settings.voxel_m, settings.coarse_voxel_m, settings.tolerance_px,
                                  settings.max_misses, settings.min_views)
    except ValueError as e:
        raise LogError(f"multiview.box_m / coarse_voxel_m: {e}") from None
    t = tick(timings, "carve", t)
    diag.update(carved_voxels=int(len(idx)), voxel_m=size, box_m=list(box))
    try:
        tree = skeleton.build(idx, origin, size, settings.slice_m, settings.min_component_voxels, settings.bridge_m)
    except ValueError as e:
        raise LogError(f"no plant carved from the {len(views)} views ({e}): check the poses, the masks "
                       "(multiview.segmenter) and the box (multiview.box_m)") from None
    stem = organs_mod.main_stem(tree, settings)
    found = organs_mod.find_organs(tree, stem, settings)
    angles, sense = organs_mod.divergence_angles(stem, found, settings.angle_sense)
    tick(timings, "skeleton_organs", t)
    diag.update(organs=len(found), angle_sense=sense, stem_length_m=float(stem.arc[-1]))
    T = traits.Trait
    out = [T("plant", "plant_height", traits.plant_height(tree.points), "m", f"z extent of the carved plant ({METHOD})"),
           T("plant", "main_stem_length", float(stem.arc[-1] - stem.arc[stem.start]), "m",
             "arc length of the skeleton's longest path from the base"),
           T("plant", "organ_count", float(len(found)), "1", f"side branches of the main stem ({METHOD})")]
    for k, o in enumerate(found):
        name = f"plant/organ_{k:02d}"
        out.append(T(name, "stem_position", o.position_m - float(stem.arc[stem.start]), "m",
                     "arc length along the main stem from its base to the organ's node"))
        out.append(T(name, "organ_length", o.length_m, "m", "geodesic reach of the organ from its stem node"))
        if k:
            out.append(T(name, "divergence_angle", angles[k - 1], "deg",
                         f"from the previous organ about the upward stem, {sense} seen from above ({METHOD})"))
            out.append(T(name, "internode_distance", o.position_m - found[k - 1].position_m, "m",
                         f"along the main stem from the previous organ's node ({METHOD})"))
    if settings.turntable_traits:
        out += plant_traits.turntable_traits(tree.points, out, diag)
    return out, {"tree": tree, "stem": stem, "organs": found, "voxel_m": size}


def _colours(tree, stem, found) -> np.ndarray:
    """Stem grey, each organ its own hue, the rest green."""
    node_col = np.tile(np.array([60, 170, 60], np.uint8), (len(tree.parent), 1))
    node_col[stem.path] = (150, 150, 150)
    for k, o in enumerate(found):
        r, g, b = colorsys.hsv_to_rgb((k * 0.618) % 1.0, 0.85, 1.0)
        node_col[o.nodes] = (int(255 * r), int(255 * g), int(255 * b))
    return node_col[tree.node]


def _record(path: Path, views, images, tree, stem, found, colours) -> None:
    import rerun as rr

    rec = rr.RecordingStream("phenorig_analysis")
    rec.save(str(path))
    rec.log("plant", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for k, (v, rgb) in enumerate(zip(views, images)):
        rec.set_time("view", sequence=k)
        rec.log("images/view", rr.Image(rgb).compress(jpeg_quality=85))
        rec.log("images/plant_mask", rr.SegmentationImage(v.mask[::2, ::2].astype(np.uint8)))
    rec.log("plant/carved", rr.Points3D(tree.points, colors=colours, radii=0.0004), static=True)
    rec.log("plant/stem", rr.LineStrips3D([stem.points], colors=[(255, 255, 255)]), static=True)
    if found:
        rec.log("plant/organs", rr.Arrows3D(origins=[o.base for o in found],
                                            vectors=[0.015 * o.direction for o in found],
                                            labels=[f"organ_{k:02d}" for k in range(len(found))]), static=True)
    rec.flush()
    rec.disconnect()


def analyze_log(reader: LogReader, info, out: Path, rrd: bool = True,
                settings: MultiviewSettings | None = None) -> Result:
    """Carve, skeleton, organs; traits.csv, cloud.ply (carved voxels coloured by organ) and analysis.rrd."""
    settings = settings or MultiviewSettings()
    out = Path(out)
    timings: dict = {}
    t = time.perf_counter()
    check_settings(settings)
    views, images, n_pairs = read_views(reader, info, settings.segmenter, keep_images=rrd)
    tick(timings, "read_segment", t)
    if len(views) < max(3, settings.min_views):
        raise LogError(f"{reader.path}: {len(views)} distinct views; carving needs views from all round the plant "
                       f"(at least multiview.min_views = {settings.min_views})")
    diag: dict = {"views": len(views)}
    try:
        measured, details = measure(views, workspace_box(info, views, settings), settings, timings, diag)
    except LogError as e:
        raise LogError(f"{reader.path}: {e}") from None
    traits.write_traits_csv(out / "traits.csv", measured)
    tree, stem, found = details["tree"], details["stem"], details["organs"]
    colours = _colours(tree, stem, found)
    cloud.write_ply(out / "cloud.ply", tree.points, colours)
    if rrd:
        _record(out / "analysis.rrd", views, images, tree, stem, found, colours)
    return Result(measured, timings=timings, pairs=n_pairs, diagnostics=diag)
