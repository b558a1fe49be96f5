"""Start the twins for every part a configuration marks as `sim`.

Each part's `sim` backend (`device/rig/parts/`) starts its own far end here
(pseudo-terminals, a virtual CAN bus, HID/I2C/USB transport objects) through
`start_twin`, importing `hil_sim` only then; the real drivers then open them
exactly as they would open hardware. What the twins share lives here: the
simulated world (the scene, its renderer and the camera heads), which reads
the turntable's angle, the vehicle's travel and the controller's LED levels.
"""

from __future__ import annotations

from . import parts
from .config import RigConfig


class SimRig:
    # The twins the world reads, when the configuration has them (set by the parts' start_twin).
    trigger = None
    grbl = None
    vehicle = None

    def __init__(self, config: RigConfig):
        self.config = config
        self.scene = self.optics = self.renderer = self.world = None
        self._closers = []
        try:
            for part in parts.parts():
                name = config[part.name]["backend"]
                start = parts.backend(part.name, name).start_twin if name == "sim" else None
                if start is not None:
                    start(self, config)
        except BaseException:
            self.close()
            raise

    def on_close(self, close) -> None:
        """close() is called when the SimRig closes, the last started first."""
        self._closers.append(close)

    def ensure_world(self, config: RigConfig):
        """The simulated world (scene, optics, renderer, camera heads), built by the first twin that needs it."""
        if self.world is not None:
            return self.world
        from hil_sim.render import StereoRenderer
        from hil_sim.scenes import build
        from hil_sim.world import SimWorld

        sim = config["sim"]
        setup = build(sim)
        field = setup.travels
        self.scene, self.optics = setup.scene, setup.optics
        self.renderer = StereoRenderer(self.scene, self.optics)
        self.world = SimWorld(self.renderer, self._angle_deg, record_truth=sim["record_pixel_truth"],
                              noise_seed=sim["seed"], ambient_lux=sim["ambient_lux"],
                              strobe_level_source=self._strobe_level,
                              travel_m_source=self._travel_m if field else None,
                              field_scene=self.scene if field else None)
        self.on_close(self.world.close)
        return self.world

    def start_pass(self) -> None:
        """The driver sets off: the simulated vehicle drives at the configured speed from now on (called when a
        distance-mode session starts; a second call changes nothing). Its distance counter is not reset, as on a
        real tractor: the session records where it found the vehicle and counts its steps from there."""
        if self.vehicle is not None and self.vehicle.speed_m_s == 0.0 and self.pass_speed_m_s > 0:
            self.vehicle.set_speed(self.pass_speed_m_s)

    def _strobe_level(self) -> float:
        """The LEDs' dimming (0..1) as the controller twin drives its PWM outputs: the mean over its
        channels (each an LED bank lit by the strobe pulse); a channel never set is at full power."""
        if self.trigger is None:
            return 1.0
        n = self.trigger.logic.n_pwm
        return sum(self.trigger.pwm.get(ch, 65535) for ch in range(n)) / (65535.0 * n)

    def _travel_m(self) -> float:
        return self.vehicle.distance_m if self.vehicle is not None else 0.0

    def _angle_deg(self) -> float:
        return self.grbl.position_deg if self.grbl is not None else 0.0

    @property
    def calibration(self):
        return self.optics.calibration

    def truth(self) -> dict:
        return self.scene.truth()

    def close(self) -> None:
        while self._closers:
            try:
                self._closers.pop()()
            except Exception:
                pass
