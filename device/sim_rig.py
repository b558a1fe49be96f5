"""Start the twins for every device a configuration marks as `sim`.

This is the one place in `device/` that imports `hil_sim`: it only starts the
far ends (pseudo-terminals, camera heads) that the real drivers then open,
exactly as they would open hardware.
"""

from __future__ import annotations

from .config import RigConfig


class SimRig:
    def __init__(self, config: RigConfig):
        from hil_sim.grbl_twin import GrblTwin
        from hil_sim.optics import SimStereoRig
        from hil_sim.render import StereoRenderer
        from hil_sim.scene import PlantScene
        from hil_sim.trigger_twin import TriggerControllerTwin
        from hil_sim.world import SimWorld

        sim = config["sim"]
        self.scene = PlantScene.generate(sim["seed"], n_leaves=sim["n_leaves"])
        self.optics = SimStereoRig.default(width=sim["width"], height=sim["height"])
        self.renderer = StereoRenderer(self.scene, self.optics)
        tt = config["turntable"]
        self.grbl = None
        if tt["backend"] == "sim":
            self.grbl = GrblTwin(steps_per_unit=tt["steps_per_degree"], max_rate_deg_s=tt["max_rate_deg_s"],
                                 accel_deg_s2=tt["accel_deg_s2"])
        angle_source = (lambda: self.grbl.position_deg) if self.grbl else (lambda: 0.0)
        self.world = SimWorld(self.renderer, angle_source, record_truth=sim["record_pixel_truth"],
                              noise_seed=sim["seed"])
        self.trigger = TriggerControllerTwin(on_fire=self.world.on_fire) if config["trigger"]["backend"] == "sim" else None

    @property
    def calibration(self):
        return self.optics.calibration

    def truth(self) -> dict:
        return self.scene.truth()

    def close(self) -> None:
        for twin in (self.trigger, self.grbl):
            if twin is not None:
                twin.close()
        self.world.close()
