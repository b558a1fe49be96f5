"""The simulated stereo head: two OpenCV-model pinhole cameras on a turntable rig.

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
