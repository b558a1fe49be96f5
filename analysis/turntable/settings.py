"""The turntable analysis's settings (``--set turntable.NAME=VALUE``)."""

from __future__ import annotations

from dataclasses import dataclass

from protocol.errors import UserError

from .. import traits


@dataclass
class AnalysisSettings:
    # The plant stands within this radius of the turntable axis (m); sets the depth range searched.
    plant_radius_m: float = 0.25
    disparity: str = "refined"  # the matcher's mode (analysis.disparity): "refined" or "bare" (the one SGBM call)
    disparity_fill: bool = False  # refined: fill the holes (a filled silhouette pixel takes the surface behind)
    view_voxel_m: float = 0.001  # per-view thinning before the merge (keeps memory bounded)
    merge_voxel_m: float = 0.0015
    sor_neighbours: int = 50  # paper 001's statistical outlier removal
    sor_std_ratio: float = 1.0
    # Points this close to the stem axis are stem, not leaf; None: measured (the stem's radius below the
    # first leaf plus 3 robust sigmas of its points' scatter).
    stem_radius_m: float | None = None
    leaf_cluster_tolerance_m: float = 0.005
    min_leaf_points: int = 300
    leaf_test: traits.LeafTest = traits.LeafTest()
    # Leaf outline at half the interior point density (see traits.LeafSurface): stereo scatter spreads
    # points beyond the true edge; the half-density contour of a blurred edge is the edge itself.
    leaf_edge_density: float = 0.5
    # Multi-view merge (paper 004): each view's turntable pose refined by ICP against the views before it,
    # then against all the others. 25 mm / 1000 iterations are the paper's.
    icp: bool = True
    icp_voxel_m: float = 0.003
    # correspondence distance per stage (m): paper 004's 25 mm first, then tighter towards the stereo noise
    icp_schedule_m: tuple = (0.025, 0.008, 0.003)
    icp_iterations: int = 1000
    icp_tolerance_m: float = 1e-5  # a round that moves the view by less (rms) ends the stage
    icp_passes: int = 2  # 1: each view against the ones before it; each further pass: against all the others
    icp_turntable_only: bool = True  # solve for the turntable's errors only: angle about z and axis shift
    # A correction must cut the view's alignment error (cloud.alignment_error, capped at the last stage's
    # distance) by this share, else the recorded pose stands: on exact poses ICP finds a slightly
    # better-fitting wrong pose (each view's stereo errors differ), a real pose error gives a large gain.
    icp_min_gain: float = 0.1
    icp_max_correction_deg: float = 10.0  # a larger correction is a failed registration: the pose is kept
    icp_max_correction_m: float = 0.03

    def __post_init__(self):
        if self.disparity not in ("refined", "bare"):
            raise UserError(f"turntable.disparity must be refined or bare, not {self.disparity!r}")
