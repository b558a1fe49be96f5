"""The rig and its parts: `Rig` opens every device of a rig configuration through its driver.

Beside it: the configuration (`config`, `fields`), the part registry (`parts/`), each device's
opening and check (`devices`), the twins (`sim_rig`) and `phenorig doctor` (`doctor`).
"""

from __future__ import annotations

from protocol.calibration import StereoCalibration

from .config import RigConfig
from .devices import configured_parts, open_part


class Rig:
    """The opened devices of one rig. Twins (if any) are started first and closed last."""

    def __init__(self, config: RigConfig):
        self.config = config
        self.sim = None
        self.parts: dict[str, object] = {}
        try:
            if config.uses_sim():
                from .sim_rig import SimRig

                self.sim = SimRig(config)
            for part in configured_parts(config):
                self.parts[part] = open_part(part, config, self.sim)
        except BaseException:
            self.close()
            raise

    @property
    def cameras(self) -> dict:
        return {side: self.parts[f"camera_{side}"] for side in ("left", "right")}

    @property
    def trigger(self):
        return self.parts["trigger"]

    @property
    def turntable(self):
        return self.parts.get("turntable")

    @property
    def calibration(self) -> StereoCalibration | None:
        """The simulator's exact calibration, or the configured file; None if a real rig has none."""
        if self.config["cameras"]["backend"] == "sim":
            return self.sim.calibration
        path = self.config.calibration_path()
        return StereoCalibration.load(path) if path else None

    def close(self) -> None:
        for dev in reversed(list(self.parts.values())):
            try:
                dev.close()
            except Exception:
                pass  # closing is best effort: the log is already safe
        self.parts.clear()
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
