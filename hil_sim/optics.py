"""The simulated stereo head: two OpenCV-model pinhole cameras on a turntable rig or on a field vehicle.

The rig is the single source of truth for the geometry: the renderer casts its
rays from it and ``rig.calibration`` hands analysis exactly the same numbers, so
any error analysis finds is its own, not a mismatch between simulator and file.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from protocol.calibration import CameraIntrinsics, StereoCalibration

BASE_SIZE = (1280, 1024)  # the size the default intrinsics below are given for
BASELINE_M = 0.089
CAMERA_DISTANCE_M = 0.75  # left camera centre, horizontally from the turntable axis
CAMERA_HEIGHT_M = 0.45  # left camera centre above the turntable top
AIM_HEIGHT_M = 0.17  # the left optical axis crosses the turntable axis here
RIGHT_ROTVEC_DEG = (0.08, -0.2, 0.05)  # small misalignment of the right camera (Rodrigues, deg)

# Intrinsics at 1280x1024: fx, fy, cx, cy and D = (k1, k2, p1, p2, k3). Principal
# points are off-centre and the two cameras differ, as real ones do.
LEFT_INTRINSICS = ((1200.0, 1200.0, 643.2, 508.7), (-0.05, 0.01, 0.0004, -0.0003, 0.0))
RIGHT_INTRINSICS = ((1203.5, 1203.5, 636.9, 514.1), (-0.047, 0.012, -0.0002, 0.0005, 0.0))

# The field head (field_side_view): a wide lens, so one head sees a young maize plant from the soil to its
# top at the 0.38-0.64 m camera-to-row distance of paper 002 (a 4 mm lens there; here ~93 x 87 deg).
FIELD_INTRINSICS_LEFT = ((540.0, 540.0, 641.8, 510.3), (-0.06, 0.012, 0.0003, -0.0002, 0.0))
FIELD_INTRINSICS_RIGHT = ((541.6, 541.6, 637.4, 514.8), (-0.058, 0.011, -0.0002, 0.0004, 0.0))
FIELD_ROW_FOOT_MARGIN_DEG = 3.0  # default pitch keeps the row's foot this far above the bottom image edge

# Inverse distortion by OpenCV's own iteration, run to convergence (its default
# stops after 5 steps, ~2e-6 px off at the corners).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT, 10, 0.0)  # < 1e-9 px at the corners


def camera_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def scale_camera_matrix(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K for an image resampled by (sx, sy), with pixel centres at integer coordinates."""
    K2 = K.astype(float).copy()
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def look_at(centre, target) -> np.ndarray:
    """world_from_camera rotation (columns x, y, z of the optical frame) with a horizontal x axis."""
    z = np.asarray(target, float) - np.asarray(centre, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])  # right in the image = horizontal in the world
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


class SimStereoRig:
    """Two cameras: K/D per camera, X_right = R X_left + T, and the left camera's pose in the world."""

    def __init__(self, image_size, K_left, D_left, K_right, D_right, R, T, world_from_left):
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.K = (np.asarray(K_left, float), np.asarray(K_right, float))
        self.D = (np.asarray(D_left, float).ravel(), np.asarray(D_right, float).ravel())
        self.R = np.asarray(R, float)
        self.T = np.asarray(T, float).ravel()
        self.world_from_left = np.asarray(world_from_left, float)
        self._rays: dict[int, np.ndarray] = {}

    @classmethod
    def default(cls, width: int = 1280, height: int = 1024) -> "SimStereoRig":
        """The phenorig turntable head; other sizes scale K (same geometry and field of view)."""
        centre = np.array([0.0, -CAMERA_DISTANCE_M, CAMERA_HEIGHT_M])
        wfl = np.eye(4)
        wfl[:3, :3] = look_at(centre, [0.0, 0.0, AIM_HEIGHT_M])
        wfl[:3, 3] = centre
        R, _ = cv2.Rodrigues(np.deg2rad(np.array(RIGHT_ROTVEC_DEG)))
        T = -R @ np.array([BASELINE_M, 0.0, 0.0])  # right centre at +baseline along left x
        Kl, Kr = camera_matrix(*LEFT_INTRINSICS[0]), camera_matrix(*RIGHT_INTRINSICS[0])
        rig = cls(BASE_SIZE, Kl, LEFT_INTRINSICS[1], Kr, RIGHT_INTRINSICS[1], R, T, wfl)
        return rig.scaled(width, height) if (width, height) != BASE_SIZE else rig

    @classmethod
    def field_side_view(cls, width: int = 1280, height: int = 1024, distance_m: float = 0.55,
                        height_m: float = 0.5, pitch_deg: float | None = None) -> "SimStereoRig":
        """The side-view head on the field vehicle, at travelled distance 0 (hil_sim/field.py frame).

        The left camera sits at (0, 0, height_m) and looks along +y at a row distance_m away, tilted
        down by pitch_deg; by default just enough (but never up) that the row's foot, the ground at
        distance_m, stays FIELD_ROW_FOOT_MARGIN_DEG above the bottom image edge, which leaves the most
        plant height in view. Image x is the direction of travel (world +x).

        The baseline is horizontal, along the direction of travel (right camera ahead, at +x): stems
        and leaf margins are mostly near-vertical edges, which give disparity across them with a
        horizontal baseline but run along a vertical one, and analysis rectifies and matches along
        image rows. Paper 002's module does not give its baseline; this is the turntable head's.
        """
        if not (distance_m > 0 and height_m > 0):
            raise ValueError("distance_m and height_m must be positive")
        (_, fy, _, cy), _ = FIELD_INTRINSICS_LEFT
        if pitch_deg is None:  # the bottom edge's angle below the axis, pinhole (barrel distortion only widens it)
            below_axis = math.degrees(math.atan((BASE_SIZE[1] - 1 - cy) / fy))
            foot = math.degrees(math.atan2(height_m, distance_m))
            pitch_deg = max(0.0, foot - below_axis + FIELD_ROW_FOOT_MARGIN_DEG)
        p = math.radians(pitch_deg)
        centre = np.array([0.0, 0.0, height_m])
        wfl = np.eye(4)
        wfl[:3, :3] = look_at(centre, centre + [0.0, math.cos(p), -math.sin(p)])
        wfl[:3, 3] = centre
        R, _ = cv2.Rodrigues(np.deg2rad(np.array(RIGHT_ROTVEC_DEG)))
        T = -R @ np.array([BASELINE_M, 0.0, 0.0])
        Kl, Kr = camera_matrix(*FIELD_INTRINSICS_LEFT[0]), camera_matrix(*FIELD_INTRINSICS_RIGHT[0])
        rig = cls(BASE_SIZE, Kl, FIELD_INTRINSICS_LEFT[1], Kr, FIELD_INTRINSICS_RIGHT[1], R, T, wfl)
        rig = rig.scaled(width, height) if (width, height) != BASE_SIZE else rig
        rig.pitch_deg = float(pitch_deg)  # the pitch chosen, for the log and the tests
        return rig

    def moved(self, offset_m) -> "SimStereoRig":
        """The same head translated in the world by offset_m (a vehicle's travel); shares the ray cache."""
        wfl = self.world_from_left.copy()
        wfl[:3, 3] += np.asarray(offset_m, float).reshape(3)
        rig = SimStereoRig(self.image_size, self.K[0], self.D[0], self.K[1], self.D[1], self.R, self.T, wfl)
        rig._rays = self._rays
        return rig

    def scaled(self, width: int, height: int) -> "SimStereoRig":
        """The same rig with the sensor resampled to width x height."""
        sx, sy = width / self.image_size[0], height / self.image_size[1]
        return SimStereoRig(
            (width, height),
            scale_camera_matrix(self.K[0], sx, sy), self.D[0],
            scale_camera_matrix(self.K[1], sx, sy), self.D[1],
            self.R, self.T, self.world_from_left,
        )

    @property
    def calibration(self) -> StereoCalibration:
        return StereoCalibration(
            self.image_size,
            CameraIntrinsics(self.K[0].copy(), self.D[0].copy()),
            CameraIntrinsics(self.K[1].copy(), self.D[1].copy()),
            self.R.copy(), self.T.copy(), self.world_from_left.copy(),
        )

    def world_from_camera(self, cam: int) -> np.ndarray:
        """4x4 pose of camera 0 (left) or 1 (right) in the world."""
        if cam == 0:
            return self.world_from_left.copy()
        left_from_right = np.eye(4)
        left_from_right[:3, :3] = self.R.T
        left_from_right[:3, 3] = -self.R.T @ self.T
        return self.world_from_left @ left_from_right

    def centre(self, cam: int) -> np.ndarray:
        return self.world_from_camera(cam)[:3, 3]

    @property
    def strobe_position(self) -> np.ndarray:
        """The strobe sits on the head, midway between the two cameras."""
        return 0.5 * (self.centre(0) + self.centre(1))

    def rays(self, cam: int) -> np.ndarray:
        """(H*W, 3) float64 ray directions in the camera frame, z = 1, for every pixel centre (row-major).

        z = 1 makes the ray parameter at a hit equal the depth Z. Cached: the
        iteration costs ~0.15 s per megapixel.
        """
        if cam not in self._rays:
            w, h = self.image_size
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
            xy = cv2.undistortPoints(pix, self.K[cam], self.D[cam], criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
            self._rays[cam] = np.column_stack([xy, np.ones(len(xy))])
        return self._rays[cam]

    def project(self, points_world, cam: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and depth Z (N,) of world points in camera 0 or 1 (OpenCV model)."""
        p = np.asarray(points_world, float).reshape(-1, 3)
        cam_from_world = np.linalg.inv(self.world_from_camera(cam))
        pc = p @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        uv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), self.K[cam], self.D[cam])
        return uv.reshape(-1, 2), pc[:, 2]

    def __repr__(self) -> str:
        w, h = self.image_size
        return f"SimStereoRig({w}x{h}, fx={self.K[0][0, 0]:.1f}, baseline={np.linalg.norm(self.T):.4f} m)"


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
