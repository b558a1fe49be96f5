"""The turntable analysis's plant and leaf traits, measured on the carved plant.

The turntable kind measures a plant cloud (height, width, convex hull volume, leaf area, tilt, each leaf's
area, tilt, length and width, the internodes between leaf bases, analysis/turntable/plant.py); the same
functions run here on the carved voxels, thinned to the turntable's merge voxel (the cloud density its
clustering and leaf surfaces are set for), so a multiview log gets the same table as a turntable log. Each
row's method starts with ``multiview_carve:`` to tell it from the organ measures; where the multiview
analysis writes a trait of the same sample itself (``plant_height``, the same z extent of the same cloud),
its own row stands.

The turntable's leaf split assumes a rosette plant: an upright stem through the base with leaves out from
it. On an inflorescence (the ROMI scan: a stem with fruits, the rosette below the box) the fruits cluster
into leaf-like parts, so the leaf traits there are of those parts, not of leaves.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import QhullError

from .. import cloud, traits
from ..turntable.plant import compute_traits
from ..turntable.settings import AnalysisSettings

METHOD_ID = "multiview_carve"


def turntable_traits(points: np.ndarray, own: list[traits.Trait], diagnostics: dict | None = None) -> list:
    """The turntable's traits of the carved points (m, z up), but those (sample, trait) ``own`` already has."""
    settings = AnalysisSettings()
    thinned, _ = cloud.voxel_downsample(points, settings.merge_voxel_m)
    diag: dict = {}
    try:
        rows = compute_traits(thinned, settings, diag)
    except (ValueError, QhullError) as e:  # too few points for a height or a hull: the organ measures still stand
        if diagnostics is not None:
            diagnostics["turntable_traits"] = f"not measured: {str(e).splitlines()[0]}"
        return []
    if diagnostics is not None:
        diagnostics["turntable_traits"] = {"points": int(len(thinned)), "leaf_clusters": diag.get("leaf_clusters"),
                                           "stem_radius_m": diag.get("stem_radius_m")}
    taken = {(t.sample, t.trait) for t in own}
    return [traits.Trait(r.sample, r.trait, r.value, r.unit,
                         f"{METHOD_ID}: {r.method} (turntable plant traits on the carved voxels at "
                         f"{settings.merge_voxel_m * 1000:g} mm)")
            for r in rows if (r.sample, r.trait) not in taken]
