"""The simulated scenes by name, as `[sim] scene` chooses them, with the optics that look at each.

A scene module provides ``build(sim) -> SimSetup`` where ``sim`` is the config's
validated [sim] section. ``travels`` scenes are world-fixed and the rig moves
over them by the vehicle's distance (the field row, a canopy plot); the others
sit on the turntable.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

# name -> module with build(sim)
SCENES = {
    "turntable": "hil_sim.scenes",
    "field": "hil_sim.scenes",
    "canopy": "hil_sim.canopy",
    "seedling": "hil_sim.seedlings",
}


@dataclass
class SimSetup:
    scene: object  # hil_sim.scene.Scene
    optics: object  # hil_sim.optics.SimStereoRig
    travels: bool = False  # the rig rides the vehicle along a world-fixed scene (scene.at_time(t) gives its surfaces)


def build(sim: dict) -> SimSetup:
    name = sim["scene"]
    if name == "turntable":
        from hil_sim.optics import SimStereoRig
        from hil_sim.scene import PlantScene

        return SimSetup(PlantScene.generate(sim["seed"], n_leaves=sim["n_leaves"], look=sim.get("look", "main")),
                        SimStereoRig.default(width=sim["width"], height=sim["height"]))
    if name == "field":  # a side-view pass along a row: the rig rides the vehicle, the wind sways the leaves
        from hil_sim.field import FieldScene
        from hil_sim.optics import SimStereoRig

        return SimSetup(FieldScene.generate(sim["seed"], n_plants=sim["n_plants"], wind_m_s=sim["wind_m_s"],
                                            look=sim.get("look", "main")),
                        SimStereoRig.field_side_view(width=sim["width"], height=sim["height"]), travels=True)
    return importlib.import_module(SCENES[name]).build(sim)
