"""The simulated rig's coupling: a frame exists only when the controller twin fires, lit by the strobe overlap."""

import queue

import numpy as np
import pytest

from device.drivers.trigger_controller import TriggerController
from hil_sim.optics import SimStereoRig
from hil_sim.render import StereoRenderer
from hil_sim.scene import PlantScene
from hil_sim.trigger_twin import TriggerControllerTwin
from hil_sim.world import EXPOSURE_LATENCY_US, SimWorld


def test_strobe_overlap_of_the_exposure_window():
    lat = EXPOSURE_LATENCY_US
    assert SimWorld.strobe_overlap_s(0.0003, (0, 1500)) == pytest.approx(0.0003)  # encloses it
    assert SimWorld.strobe_overlap_s(0.0003, (lat + 100, 1500)) == pytest.approx(0.0002)  # starts late
    assert SimWorld.strobe_overlap_s(0.0003, (lat + 400, 1500)) == 0.0  # after the exposure
    assert SimWorld.strobe_overlap_s(0.0003, None) == 0.0


@pytest.fixture
def sim():
    renderer = StereoRenderer(PlantScene.generate(0), SimStereoRig.default(160, 128))
    world = SimWorld(renderer, angle_deg_source=lambda: 0.0)
    twin = TriggerControllerTwin(on_fire=world.on_fire)
    tc = TriggerController(twin.port)
    tc.open()
    for h in world.heads.values():
        h.connect()
        h.start()
    yield world, tc
    tc.close()
    twin.close()
    world.close()


def test_frames_only_when_the_twin_fires(sim):
    world, tc = sim
    tc.configure_lines(0b11, 100)
    tc.set_strobe(0, 1500)
    tc.arm()
    for h in world.heads.values():
        with pytest.raises(queue.Empty):
            h.frames.get(timeout=0.2)
    tc.fire()
    ev = tc.wait_event(2.0)
    frames = {side: h.frames.get(timeout=5.0) for side, h in world.heads.items()}
    assert ev.trigger_id == 1
    assert frames["left"]["frame_id"] == frames["right"]["frame_id"] == 1


def test_only_the_fired_line_exposes(sim):
    world, tc = sim
    tc.configure_lines(0b01, 100)  # left camera's line only
    tc.arm()
    tc.fire()
    tc.wait_event(2.0)
    assert world.heads["left"].frames.get(timeout=5.0)["frame_id"] == 1
    with pytest.raises(queue.Empty):
        world.heads["right"].frames.get(timeout=0.5)


def test_strobe_outside_the_exposure_leaves_the_frame_dark(sim):
    world, tc = sim
    tc.configure_lines(0b11, 100)
    tc.arm()
    tc.set_strobe(0, 1500)
    tc.fire()
    lit = world.heads["left"].frames.get(timeout=5.0)["image"]
    tc.set_strobe(5000, 1500)  # fires well after the 0.3 ms exposure has ended
    tc.fire()
    dark = world.heads["left"].frames.get(timeout=5.0)["image"]
    assert np.mean(dark) < 0.2 * np.mean(lit)


def test_ambient_light_reaches_the_light_sensor_and_the_frames(sim):
    """One sun for the scene: the VEML7700 twin reads it and unlit frames brighten with it."""
    from device.rig import config
    from device.drivers.veml7700 import Veml7700
    from device.rig.sim_rig import SimRig

    world, tc = sim
    tc.configure_lines(0b11, 100)
    tc.arm()
    tc.set_strobe(5000, 100)  # strobe after the exposure: ambient light only

    def unlit_mean():
        tc.fire()
        return float(np.mean(world.heads["left"].frames.get(timeout=5.0)["image"]))

    world.ambient_lux = 2000.0
    dim = unlit_mean()
    world.ambient_lux = 20000.0
    bright = unlit_mean()
    assert 5 < bright / dim < 12  # 10x the light, less the read-noise floor and clipping

    cfg = config.load(config.builtin("sim")).with_values(sim={"width": 160, "height": 128, "ambient_lux": 1234.0})
    rig = SimRig(cfg)
    try:
        lux = Veml7700(rig.light_twin).open().read_lux(auto=True)
        assert lux == pytest.approx(1234.0, rel=0.03)
        rig.world.ambient_lux = 40000.0
        assert Veml7700(rig.light_twin).open().read_lux(auto=True) == pytest.approx(40000.0, rel=0.03)
    finally:
        rig.close()


def test_a_sim_camera_that_stays_unplugged_is_a_clear_link_loss():
    from device.cameras.base import CameraLinkLost
    from device.cameras.sim import SimCamera

    renderer = StereoRenderer(PlantScene.generate(0), SimStereoRig.default(160, 128))
    world = SimWorld(renderer, angle_deg_source=lambda: 0.0)
    try:
        cam = SimCamera("left", world.heads["left"])
        cam.open()
        world.unplug_camera("left")
        with pytest.raises(CameraLinkLost, match="camera left: the simulated camera is unplugged"):
            cam.get_frame(0.1)
        with pytest.raises(CameraLinkLost, match="camera left: did not come back within 0.3 s"):
            cam.reconnect(0.3, backoff=(0.05, 0.1))
        world.replug_camera("left")
        cam.reconnect(1.0)
        assert cam.reconnects == 1
    finally:
        world.close()
