"""The nadir canopy scene (hil_sim/canopy.py): optics, exact footprint truth, rendering with sun and shadows."""

import math

import numpy as np
import pytest

from hil_sim import canopy as C
from hil_sim import textures as tex
from hil_sim.render import AMBIENT_DN_PER_S, StereoRenderer, Sun
from hil_sim.scene import Surface, grid_faces
from protocol import labels as L

W, H = 320, 256


def plate(z, tilt_deg=0.0, half=3.0, label=L.leaf(0)):
    """A flat square leaf plate through (0, 0, z), tilted about the x axis, far larger than the view."""
    t = math.radians(tilt_deg)
    x, y = np.meshgrid(np.linspace(-half, half, 5), np.linspace(-half, half, 5))
    verts = np.stack([x.ravel(), y.ravel() * math.cos(t), z + y.ravel() * math.sin(t)], -1)
    uv = np.stack([(x.ravel() + half) / (2 * half), (y.ravel() + half) / (2 * half)], -1)
    return Surface("plate", verts, grid_faces(5, 5), uv, label, tex.leaf_texture(np.random.default_rng(0)), rotates=False)


def bare_scene(surfaces):
    scene = C.CanopyScene(surfaces, {"spikes": False})
    scene.wind_m_s = 0.0
    scene._spike_face_owner = np.zeros(0, np.int64)
    return scene


@pytest.fixture(scope="module")
def plot():
    scene = C.CanopyScene.generate(5, lai=2.0, spikes=True)
    rig = C.nadir_rig(W, H, scene.params["camera_height_m"])
    scene.footprint_rig = rig
    return scene, rig, scene.truth()


def test_nadir_rig_is_paper_000s_head():
    rig = C.nadir_rig(1280, 1024, 1.5)
    assert rig.K[0][0, 0] == 1600.0  # 16 mm on 10 um pixels
    assert np.linalg.norm(rig.T) == pytest.approx(0.05)
    axis = rig.world_from_left[:3, 2]
    assert math.degrees(math.acos(-axis[2])) == pytest.approx(C.NADIR_TILT_DEG)
    assert rig.centre(0)[2] == pytest.approx(1.5)
    small = C.nadir_rig(640, 512, 1.5)
    assert small.K[0][0, 0] == pytest.approx(800.0)


def test_truth_of_a_horizontal_plate_filling_the_footprint():
    rig = C.nadir_rig(W, H, 1.4, tilt_deg=0.0)
    truth = bare_scene([plate(0.3)]).truth(rig=rig)
    fp = C.Footprint(rig)
    assert truth["lai"] == pytest.approx(1.0, rel=1e-9)
    assert truth["leaf_area"] == pytest.approx(float(fp.cross_section(0.3)), rel=1e-9)
    assert truth["leaf_area"] == pytest.approx((0.9 * W) * (0.9 * H) * 1.1**2 / rig.K[0][0, 0] ** 2, rel=1e-9)
    assert truth["mean_tilt_angle"] == pytest.approx(0.0, abs=1e-9) and truth["lad_0_5"] == pytest.approx(1.0)
    assert truth["plant_height"] == pytest.approx(0.3)
    assert truth["canopy_height_p50"] == pytest.approx(0.3) and truth["canopy_height_p95"] == pytest.approx(0.3)
    # one ray per pixel centre: the pixel grid samples the footprint to a fraction of a pixel at its border
    assert truth["leaf_area_visible"] == pytest.approx(truth["leaf_area"], rel=3e-3)
    assert truth["lai_visible"] == pytest.approx(1.0, rel=3e-3)


def test_truth_of_a_tilted_plate_and_of_a_hidden_second_layer():
    rig = C.nadir_rig(W, H, 1.4)  # 2 deg off nadir: the footprint pyramid is oblique
    truth = bare_scene([plate(0.3, 35.0)]).truth(rig=rig)
    # independent Monte Carlo of the definition: area / S(h) over the plate's points inside the pyramid
    fp = C.Footprint(rig)
    rng = np.random.default_rng(0)
    t = math.radians(35.0)
    x, y = rng.uniform(-1.0, 1.0, (2, 400_000))
    p = np.stack([x, y * math.cos(t), 0.3 + y * math.sin(t)], -1)
    inside = ((p - fp.centre) @ fp.planes.T >= 0).all(axis=1)
    dA = 4.0 / len(x)
    assert truth["leaf_area"] == pytest.approx(inside.sum() * dA, rel=0.01)
    assert truth["lai"] == pytest.approx((dA / fp.cross_section(p[inside, 2])).sum(), rel=0.01)
    assert abs(truth["lai"] - 1 / math.cos(t)) < 0.05  # close to the column value, not equal: perspective
    assert truth["mean_tilt_angle"] == pytest.approx(35.0) and truth["lad_35_40"] == pytest.approx(1.0)
    two = bare_scene([plate(0.3), plate(0.1, label=L.leaf(1))]).truth(rig=rig)
    assert two["lai"] == pytest.approx(2.0, rel=1e-9)  # both layers count...
    assert two["lai_visible"] == pytest.approx(1.0, rel=3e-3)  # ...the camera sees one
    assert two["canopy_height_p50"] == pytest.approx(0.3)


def test_generated_plot_is_deterministic_and_meets_its_lai(plot):
    scene, rig, truth = plot
    again = C.CanopyScene.generate(5, lai=2.0, spikes=True)
    assert np.array_equal(again.surfaces[-1].vertices, scene.surfaces[-1].vertices)
    assert scene.params["plot_lai"] == pytest.approx(2.0, rel=0.25)
    leaves = np.concatenate([s.vertices for s in scene.surfaces if L.is_leaf(s.label)])
    assert leaves[:, 2].min() > 0.0  # no leaf in the soil
    assert 0.5 < truth["lai"] / scene.params["plot_lai"] < 2.0
    assert truth["leaf_area_visible"] < truth["leaf_area"]  # overlap hides leaves
    assert truth["canopy_height_p50"] < truth["canopy_height_p75"] < truth["canopy_height_p95"] < truth["plant_height"]
    assert truth["spike_count"] >= 3 and truth["canopy_height_p50"] < truth["spike_top_height"] < truth["plant_height"]
    assert sum(v for k, v in truth.items() if k.startswith("lad_")) == pytest.approx(1.0)


def test_rendered_pixels_agree_with_the_truth(plot):
    """The renderer's per-pixel depth and labels (raw left image) give the same heights and cover."""
    scene, rig, truth = plot
    out = StereoRenderer(scene, rig).render(0.0, C.exposure_for_white_level(300, scene), strobe_overlap_s=0.0,
                                            ambient=AMBIENT_DN_PER_S * C.SKY_LUX / C.REFERENCE_LUX)
    rays = rig.rays(0).reshape(H, W, 3) @ rig.world_from_left[:3, :3].T
    z = rig.centre(0)[2] + out.left.depth * rays[..., 2]
    m = C.FOOTPRINT_MARGIN
    inner = (slice(int(m * H) + 1, int((1 - m) * H) - 1), slice(int(m * W) + 1, int((1 - m) * W) - 1))
    plant = L.is_plant(out.left.labels[inner])
    assert plant.mean() == pytest.approx(truth["plant_pixel_share"], abs=0.02)
    assert np.percentile(z[inner][plant], 50) == pytest.approx(truth["canopy_height_p50"], abs=0.005)
    assert np.percentile(z[inner][plant], 95) == pytest.approx(truth["canopy_height_p95"], abs=0.005)
    assert (out.left.labels == L.SPIKE).any() and (out.left.labels == L.SOIL).any()


def test_sun_casts_hard_shadows():
    """Sun low from +x: the plate's shadow falls towards -x, where the camera sees bare soil."""
    rig = C.nadir_rig(W, H, 1.2, tilt_deg=0.0)
    soil = C._soil(np.random.default_rng(0))
    scene = bare_scene(soil + [plate(0.2, half=0.1)])
    scene.sun = Sun.from_angles(45.0, 0.0, 5e6)  # shadow offset by 0.2 m towards -x
    out = StereoRenderer(scene, rig).render(0.0, 2e-5, strobe_overlap_s=0.0, ambient=2e5)
    shadow, _ = rig.project(np.array([[-0.2, 0.0, 0.0]]), 0)
    sunny, _ = rig.project(np.array([[0.2, 0.0, 0.0]]), 0)
    (us, vs), (ul, vl) = np.rint(shadow[0]).astype(int), np.rint(sunny[0]).astype(int)
    img = out.left.image.astype(float).sum(axis=2)
    assert out.left.labels[vs, us] == L.SOIL and out.left.labels[vl, ul] == L.SOIL
    patch = lambda u, v: img[v - 3:v + 4, u - 3:u + 4].mean()  # noqa: E731
    assert patch(us, vs) < 0.3 * patch(ul, vl)
    overcast = StereoRenderer(bare_scene(soil + [plate(0.2, half=0.1)]), rig).render(
        0.0, 2e-5, strobe_overlap_s=0.0, ambient=2e5).left.image.astype(float).sum(axis=2)
    assert overcast[vs - 3:vs + 4, us - 3:us + 4].mean() == pytest.approx(patch(us, vs), rel=0.1)  # sky light only


def test_saturation_grows_with_exposure(plot):
    scene, rig, _ = plot
    r = StereoRenderer(scene, rig)
    amb = AMBIENT_DN_PER_S * C.SKY_LUX / C.REFERENCE_LUX
    shares = [float((r.render(0.0, C.exposure_for_white_level(w, scene), strobe_overlap_s=0.0, ambient=amb)
                     .left.image.max(axis=2) == 255).mean()) for w in (200, 900)]
    assert shares[0] < 0.01 and shares[1] > 0.03


def test_wind_moves_the_leaves_and_the_truth_follows():
    scene = C.CanopyScene.generate(6, lai=0.5, wind_m_s=5.0, canopy_top_m=0.3)
    rig = C.nadir_rig(W, H, scene.params["camera_height_m"])
    scene.footprint_rig = rig
    rest, later = scene.at_time(0.0), scene.at_time(0.4)
    assert [len(s.vertices) for s in rest] == [len(s.vertices) for s in later]
    moved = [np.abs(a.vertices - b.vertices).max() for a, b in zip(rest, later) if L.is_leaf(a.label)]
    assert max(moved) > 0.003
    assert scene.truth(0.0)["mean_tilt_angle"] != scene.truth(0.4)["mean_tilt_angle"]
    calm = C.CanopyScene.generate(6, lai=0.5, canopy_top_m=0.3)
    assert all(a is b for a, b in zip(calm.at_time(0.0), calm.at_time(3.0)))


def test_scene_registry_builds_the_canopy_from_the_config():
    from device.rig.config import parse
    from hil_sim.scenes import build

    cfg = parse('[sim]\nscene = "canopy"\nwidth = 320\nheight = 256\nseed = 3\ncanopy_lai = 1.5\n', "t.toml")
    setup = build(cfg["sim"])
    assert not setup.travels and setup.optics.image_size == (W, H)
    assert setup.scene.params["lai_target"] == 1.5 and setup.scene.sun is not None
    assert setup.scene.footprint_rig is setup.optics
