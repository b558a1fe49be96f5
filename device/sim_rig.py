"""Start the twins for every device a configuration marks as `sim`.

This is the one place in `device/` that imports `hil_sim`: it only starts the
far ends (pseudo-terminals, camera heads, a virtual CAN bus, HID/I2C/USB
transport objects) that the real drivers then open, exactly as they would open
hardware.
"""

from __future__ import annotations

import itertools
import os

from .config import RigConfig

_channels = itertools.count()


class SimRig:
    def __init__(self, config: RigConfig):
        self._closers = []
        try:
            self._start(config)
        except BaseException:
            self.close()
            raise

    def _start(self, config: RigConfig) -> None:
        sim = config["sim"]
        self.scene = self.optics = self.renderer = self.world = None
        self.grbl = self.trigger = self.hid_bus = self.light_twin = self.vehicle = self.usb_backend = None
        if config["cameras"]["backend"] == "sim" or config["trigger"]["backend"] == "sim":
            from hil_sim.render import StereoRenderer
            from hil_sim.scenes import build
            from hil_sim.world import SimWorld

            setup = build(sim)
            field = setup.travels
            self.scene, self.optics = setup.scene, setup.optics
            self.renderer = StereoRenderer(self.scene, self.optics)
            self.world = SimWorld(self.renderer, self._angle_deg, record_truth=sim["record_pixel_truth"],
                                  noise_seed=sim["seed"], ambient_lux=sim["ambient_lux"],
                                  strobe_level_source=self._strobe_level,
                                  travel_m_source=self._travel_m if field else None,
                                  field_scene=self.scene if field else None)
            self._closers.append(self.world.close)
        tt = config["turntable"]
        if tt["backend"] == "sim":
            from hil_sim.grbl_twin import GrblTwin

            self.grbl = GrblTwin(steps_per_unit=tt["steps_per_degree"], max_rate_deg_s=tt["max_rate_deg_s"],
                                 accel_deg_s2=tt["accel_deg_s2"])
            self._closers.append(self.grbl.close)
        if config["trigger"]["backend"] == "sim":
            from hil_sim.trigger_twin import TriggerControllerTwin

            self.trigger = TriggerControllerTwin(on_fire=self.world.on_fire)
            self._closers.append(self.trigger.close)
        relay = config["relay"]
        if relay["backend"] == "sim":
            from hil_sim.hid_relay_twin import HidRelayTwin, TwinBus

            self.relay_serial = "PHNR1"
            self.hid_bus = TwinBus([HidRelayTwin(self.relay_serial, channels=relay["channels"])])
        light = config["light_sensor"]
        if light["backend"] == "sim":
            from hil_sim.veml7700_twin import Veml7700Twin

            lux = (lambda: self.world.ambient_lux) if self.world else (lambda: sim["ambient_lux"])
            self.light_twin = Veml7700Twin(lux, address=light["address"], seed=sim["seed"])
        odo = config["odometry"]
        if odo["backend"] == "sim":
            from hil_sim.vehicle_twin import VehicleTwin

            self.can_channel = f"phenorig-sim-{os.getpid()}-{next(_channels)}"
            # Parked at the start of the row, its ECU already broadcasting (speed 0, the counter where it is),
            # until a distance pass begins (start_pass): a pass built on a loaded machine would otherwise
            # begin wherever the vehicle had got to meanwhile, past the end of a short simulated row.
            self._pass_speed_m_s = float(odo["speed_m_s"])
            self.vehicle = VehicleTwin(self.can_channel, speed_m_s=0.0, seed=sim["seed"])
            self._closers.append(self.vehicle.close)
        if config["usb"]["backend"] == "sim":
            from hil_sim.usb_twin import UsbTwinBackend, UsbTwinDevice

            self.usb_backend = UsbTwinBackend([
                UsbTwinDevice(d["vid"], d["pid"], d.get("serial") or None, "phenorig sim", d["name"],
                              bus=1, address=i + 2, port_numbers=(i + 1,))
                for i, d in enumerate(config["usb"]["devices"])])

    def start_pass(self) -> None:
        """The driver sets off: the simulated vehicle drives at the configured speed from now on (called when a
        distance-mode session starts; a second call changes nothing). Its distance counter is not reset, as on a
        real tractor: the session records where it found the vehicle and counts its steps from there."""
        if self.vehicle is not None and self.vehicle.speed_m_s == 0.0 and self._pass_speed_m_s > 0:
            self.vehicle.set_speed(self._pass_speed_m_s)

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
