"""`phenorig import --romi DIR`: a ROMI plant-imager scan (one camera on a circle around the plant) as a log.

ROMI's scan layout: ``images/NNNNN_rgb.jpg`` and, per image, ``metadata/images/NNNNN_rgb.json`` with the
commanded pose ``approximate_pose`` [x, y, z (mm), pan, tilt (deg)] in the gantry's frame, and optionally
``colmap_camera``: COLMAP's camera model (OPENCV: fx, fy, cx, cy, k1, k2, p1, p2) and world-to-camera
extrinsics (``rotmat``, ``tvec`` in mm). The fileset's ``metadata/images.json`` ``workspace`` box (mm), where
given, goes into the session as ``workspace_m`` (the multiview analysis carves that box). ``--colmap-metadata DIR2`` names another folder of those files
(ROMI's older layout keeps them apart). Consecutive views are a pair: the same camera moved a few
centimetres along the circle, each view at its own pose (``world_from_left`` and ``world_from_right``, so the
pair's stereo geometry comes from the two poses). Without COLMAP extrinsics the commanded pose is used: the
camera at (x, y, z) looking horizontally at ``pan`` + 90 deg (ROMI's convention: pan 270 looks along +x;
angles counter-clockwise seen from above), tilted down by ``tilt``. Without COLMAP intrinsics the import stops: no focal length can be guessed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from protocol.calibration import CameraIntrinsics, StereoCalibration
from protocol.errors import UserError

from .pairs_csv import PairRow

MULTIVIEW = "multiview"


class RomiError(UserError):
    pass


def _metadata(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise RomiError(f"{path}: cannot read ({e.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RomiError(f"{path}: not a JSON metadata file ({e})") from None


def pose_from_colmap(rotmat, tvec) -> np.ndarray:
    """world_from_camera (4x4, metres) of COLMAP's world-to-camera extrinsics in millimetres."""
    R, t = np.asarray(rotmat, float), np.asarray(tvec, float) / 1000.0
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ t
    return T


def pose_from_commanded(x_mm: float, y_mm: float, z_mm: float, pan_deg: float, tilt_deg: float) -> np.ndarray:
    """world_from_camera (4x4, metres) of a commanded pose: optical axis at pan + 90 deg, tilted down by tilt,
    image x to the camera's right, image y down (the gantry's z up)."""
    pan, tilt = math.radians(pan_deg + 90.0), math.radians(tilt_deg)
    forward = np.array([math.cos(pan) * math.cos(tilt), math.sin(pan) * math.cos(tilt), -math.sin(tilt)])
    right = np.array([math.sin(pan), -math.cos(pan), 0.0])
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, down, forward])
    T[:3, 3] = np.array([x_mm, y_mm, z_mm]) / 1000.0
    return T


def read_workspace(folder: str | Path) -> list[float] | None:
    """The box the plant stands in, [x0, x1, y0, y1, z0, z1] in metres, from the scan's
    ``metadata/images.json`` (``workspace``, mm); None where the scan has none."""
    path = Path(folder) / "metadata" / "images.json"
    if not path.is_file():
        return None
    ws = _metadata(path).get("workspace")
    try:
        box = [float(ws[a][i]) / 1000.0 for a in ("x", "y", "z") for i in (0, 1)]
    except (TypeError, KeyError, IndexError, ValueError):
        return None
    return box if all(box[i] < box[i + 1] for i in (0, 2, 4)) else None


def read_scan(folder: str | Path, colmap_folder: str | Path | None = None) -> tuple[StereoCalibration, list[PairRow]]:
    """The calibration (the camera's intrinsics; R, T and world_from_left of the first pair) and one pair row per
    two consecutive views, each with both views' poses."""
    folder = Path(folder)
    images = sorted((folder / "images").glob("*_rgb.jpg"))
    if len(images) < 2:
        raise RomiError(f"{folder}: no ROMI scan here (expected images/NNNNN_rgb.jpg, at least two)")
    meta_dir = Path(colmap_folder) / "images" if colmap_folder else folder / "metadata" / "images"
    metas = []
    for img in images:
        m = _metadata(meta_dir / f"{img.stem}.json")
        if colmap_folder and (folder / "metadata" / "images" / f"{img.stem}.json").is_file():
            m = {**_metadata(folder / "metadata" / "images" / f"{img.stem}.json"), **m}
        metas.append(m)
    camera = next((m["colmap_camera"]["camera_model"] for m in metas if "colmap_camera" in m), None)
    if camera is None:
        raise RomiError(f"{meta_dir}: no colmap_camera in the metadata, so no focal length for the camera "
                        "(give --colmap-metadata DIR with ROMI's colmap_camera files)")
    if camera.get("model") != "OPENCV":
        raise RomiError(f"{meta_dir}: COLMAP camera model {camera.get('model')!r} (only OPENCV is read)")
    fx, fy, cx, cy, k1, k2, p1, p2 = camera["params"]
    cam = CameraIntrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), np.array([k1, k2, p1, p2, 0.0]))
    poses = []
    for img, m in zip(images, metas):
        if "colmap_camera" in m and "rotmat" in m["colmap_camera"]:
            poses.append(pose_from_colmap(m["colmap_camera"]["rotmat"], m["colmap_camera"]["tvec"]))
        elif "approximate_pose" in m:
            poses.append(pose_from_commanded(*m["approximate_pose"]))
        else:
            raise RomiError(f"{meta_dir / (img.stem + '.json')}: no pose (approximate_pose or colmap_camera)")
    rows = [PairRow(left=images[k], right=images[k + 1], view=k, world_from_left=poses[k],
                    world_from_right=poses[k + 1]) for k in range(len(images) - 1)]
    right_from_left = np.linalg.inv(poses[1]) @ poses[0]
    calib = StereoCalibration((int(camera["width"]), int(camera["height"])), cam, cam, right_from_left[:3, :3],
                              right_from_left[:3, 3], poses[0])
    return calib, rows
