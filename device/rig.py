"""Open every device of a rig configuration through its driver."""

from __future__ import annotations

from .cameras.base import Camera
from .config import ConfigError, RigConfig
from .drivers.grbl_turntable import GrblTurntable
from .drivers.trigger_controller import TriggerController


class Rig:
    """The opened devices of one rig. Twins (if any) are started first and closed last."""

    def __init__(self, config: RigConfig):
        self.config = config
        self.sim = None
        self.cameras: dict[str, Camera] = {}
        self.trigger: TriggerController | None = None
        self.turntable: GrblTurntable | None = None
        try:
            if config.uses_sim():
                from .sim_rig import SimRig

                self.sim = SimRig(config)
            self._open_devices()
        except BaseException:
            self.close()
            raise

    def _open_devices(self) -> None:
        cfg = self.config
        if cfg["cameras"]["backend"] == "sim":
            from .cameras.sim import SimCamera

            for name in ("left", "right"):
                cam = SimCamera(name, self.sim.world.heads[name])
                cam.open()
                self.cameras[name] = cam
        port = self.sim.trigger.port if cfg["trigger"]["backend"] == "sim" else cfg["trigger"]["port"]
        self.trigger = TriggerController(port)
        self.trigger.open()
        tt = cfg["turntable"]
        port = self.sim.grbl.port if tt["backend"] == "sim" else tt["port"]
        self.turntable = GrblTurntable(port, steps_per_degree=tt["steps_per_degree"])
        self.turntable.open()

    @property
    def calibration(self):
        if self.sim is not None:
            return self.sim.calibration
        raise ConfigError(f"{self.config.source}: a real rig needs a calibration file (not yet supported)")

    def close(self) -> None:
        for cam in self.cameras.values():
            cam.close()
        for dev in (self.trigger, self.turntable):
            if dev is not None:
                dev.close()
        if self.sim is not None:
            self.sim.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
