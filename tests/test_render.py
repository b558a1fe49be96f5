"""Renderer against exact answers: plane depth, projected area, calibration, exposure model."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from hil_sim import render as rd
from hil_sim.optics import SimStereoRig, rot_z
from hil_sim.render import StereoRenderer
from hil_sim.scene import PlantScene, Scene
from protocol import labels as L
from protocol.calibration import StereoCalibration

EXPOSURE = 3e-4
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)


@pytest.fixture(scope="module")
def rig():
    return SimStereoRig.default(640, 512)


def disc_facing_left(rig, distance=0.6, tilt_deg=30.0, radius=0.05, **kw):
    """A disc on the left optical axis, its normal tilted from the viewing direction about camera x."""
    wfl = rig.world_from_left
    c_cam = np.array([0.0, 0.0, distance])
    t = math.radians(tilt_deg)
    n_cam = np.array([0.0, math.sin(t), -math.cos(t)])
    centre = wfl[:3, :3] @ c_cam + wfl[:3, 3]
    normal = wfl[:3, :3] @ n_cam
    return Scene.textured_disc(centre, normal, radius, rotates=False, **kw), c_cam, n_cam


def pixel_rays(K, D, shape):
    h, w = shape
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xy = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K, D, criteria=CRIT).reshape(h, w, 2)
    return np.concatenate([xy, np.ones((h, w, 1))], axis=2)


def outline_mask(points_px, shape, grow_px):
    """Filled projected outline, grown (> 0) or shrunk (< 0) by whole pixels."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(points_px * 16).astype(np.int32)], 1, shift=4)
    k = np.ones((2 * abs(grow_px) + 1,) * 2, np.uint8)
    return (cv2.dilate(m, k) if grow_px > 0 else cv2.erode(m, k)).astype(bool)


def shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_disc_depth_is_the_plane_depth(rig):
    scene, c, n = disc_facing_left(rig)
    out = StereoRenderer(scene, rig).render(0.0, EXPOSURE)
    disc = out.left.labels == L.leaf(0)
    assert disc.sum() > 5000
    d = pixel_rays(rig.K[0], rig.D[0], disc.shape)[disc]
    z_plane = (n @ c) / (d @ n)  # ray (x, y, 1) meets the plane n.(X - c) = 0 at depth Z
    np.testing.assert_allclose(out.left.depth[disc], z_plane, rtol=2e-6)
    # the backdrop is behind it at a finite depth, labelled background
    assert np.all(np.isfinite(out.left.depth)) and set(np.unique(out.left.labels)) == {L.BACKGROUND, L.leaf(0)}
    assert out.left.depth[~disc].min() > 1.0


def test_disc_labels_match_its_projection_in_both_cameras(rig):
    """Pixel count = projected area (pixels), and the outline is where the calibration projects it."""
    scene, c, n = disc_facing_left(rig)
    out = StereoRenderer(scene, rig).render(0.0, EXPOSURE)
    cal = StereoCalibration.from_dict(rig.calibration.to_dict())
    rim_world = scene.surfaces[0].vertices[-181:-1]  # outer ring of the disc mesh (a 180-gon, seam repeated)
    wfl = cal.world_from_left
    rim_left = (rim_world - wfl[:3, 3]) @ wfl[:3, :3]  # world -> left optical frame
    rim_right = rim_left @ cal.R.T + cal.T  # X_right = R X_left + T
    for view, X, cam in ((out.left, rim_left, cal.left), (out.right, rim_right, cal.right)):
        px, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.D)
        px = px.reshape(-1, 2)
        disc = view.labels == L.leaf(0)
        assert disc.sum() == pytest.approx(shoelace(px), rel=0.01)
        assert np.all(disc[outline_mask(px, disc.shape, -2)])
        assert not np.any(disc[~outline_mask(px, disc.shape, 2)])


def test_disc_pixel_footprints_sum_to_its_area(rig):
    """Without distortion, each pixel covers h^2 / |n.d|^3 / (fx fy) m2 of the plane: the sum is pi r^2."""
    K = rig.K[0]
    flat = SimStereoRig(rig.image_size, K, np.zeros(5), rig.K[1], np.zeros(5), rig.R, rig.T, rig.world_from_left)
    radius = 0.04
    scene, c, n = disc_facing_left(flat, distance=0.5, tilt_deg=40.0, radius=radius)
    out = StereoRenderer(scene, flat).render(0.0, EXPOSURE)
    disc = out.left.labels == L.leaf(0)
    h, w = disc.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)[disc]
    footprint = (n @ c) ** 2 / np.abs(d @ n) ** 3 / (K[0, 0] * K[1, 1])
    polygon_area = 0.5 * 180 * radius**2 * math.sin(2 * math.pi / 180)
    assert footprint.sum() == pytest.approx(polygon_area, rel=0.01)


def test_turntable_rotation_is_counter_clockwise(rig):
    p_t = np.array([0.1, 0.0, 0.08])
    scene = Scene.textured_disc(p_t, [0, 0, 1], 0.015, rotates=True)
    r = StereoRenderer(scene, rig)
    for angle in (0.0, math.pi / 2, 2.0):
        out = r.render(angle, EXPOSURE)
        (u, v), = rig.project(rot_z(angle) @ p_t, 0)[0]
        ys, xs = np.nonzero(out.left.labels == L.leaf(0))
        assert abs(xs.mean() - u) < 1.0 and abs(ys.mean() - v) < 1.5
        assert out.left.depth[int(round(v)), int(round(u))] == pytest.approx(rig.project(rot_z(angle) @ p_t, 0)[1][0], abs=3e-3)


def test_rays_reproject_to_pixel_centres_and_scaling_keeps_geometry(rig):
    w, h = rig.image_size
    px, _ = cv2.projectPoints(rig.rays(1), np.zeros(3), np.zeros(3), rig.K[1], rig.D[1])
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    assert np.abs(px.reshape(-1, 2) - np.stack([u.ravel(), v.ravel()], 1)).max() < 1e-6
    full = SimStereoRig.default()
    pts = np.array([[0.0, 0.0, 0.17], [0.15, -0.1, 0.4], [-0.2, 0.1, 0.0]])
    for cam in (0, 1):
        a, _ = full.project(pts, cam)
        b, _ = rig.project(pts, cam)
        np.testing.assert_allclose((a + 0.5) / 2 - 0.5, b, atol=1e-9)  # 640x512 is 1280x1024 halved
    # The left optical axis crosses the turntable axis at z = 0.17 m, the baseline is 89 mm and horizontal.
    cal = full.calibration
    axis = cal.world_from_left[:3, 2]
    centre = cal.world_from_left[:3, 3]
    s = -centre[1] / axis[1]
    assert centre + s * axis == pytest.approx([0.0, 0.0, 0.17], abs=1e-12)
    assert np.hypot(centre[0], centre[1]) == pytest.approx(0.75)
    assert cal.baseline_m == pytest.approx(0.089, abs=1e-12)
    assert (full.centre(1) - full.centre(0))[2] == pytest.approx(0.0, abs=1e-12)


def test_uniform_disc_brightness_follows_the_exposure_model(rig):
    albedo, gain = 0.15, 1.2
    scene, c, n = disc_facing_left(rig, texture=np.full((8, 8, 3), albedo, np.float32), backdrop=False)
    r = StereoRenderer(scene, rig)
    out = r.render(0.0, EXPOSURE, gain=gain, noise_seed=3)
    disc = out.left.labels == L.leaf(0)
    # analytic: the hit point of each pixel ray, the strobe midway between the cameras
    d = pixel_rays(rig.K[0], rig.D[0], disc.shape)[disc]
    X = d * ((n @ c) / (d @ n))[:, None]
    wfl = rig.world_from_left
    light = (rig.strobe_position - wfl[:3, 3]) @ wfl[:3, :3]
    to_light = light - X
    dist = np.linalg.norm(to_light, axis=1)
    shading = np.abs(to_light @ n) / dist * (0.75 / dist) ** 2
    expect = gain * albedo * (rd.AMBIENT_DN_PER_S * EXPOSURE + rd.STROBE_DN_PER_S * EXPOSURE * shading)
    got = out.left.image[disc].astype(float)
    err = got - expect[:, None]
    assert 60 < expect.mean() < 200
    assert abs(err.mean()) < 0.1  # unbiased
    sigma = np.sqrt(gain * expect / rd.ELECTRONS_PER_DN + rd.READ_NOISE_DN**2)
    assert err.std() == pytest.approx(np.sqrt((sigma**2).mean() + 1 / 12), rel=0.05)  # noise + rounding
    # nothing hit: infinite depth, background label, only read noise
    assert np.all(np.isinf(out.left.depth[~disc])) and np.all(out.left.labels[~disc] == L.BACKGROUND)
    assert out.left.image[~disc].mean() < 1.0
    # strobe off: ambient only
    amb = r.render(0.0, EXPOSURE, gain=gain, strobe_overlap_s=0.0).left.image[disc].astype(float)
    assert amb.mean() == pytest.approx(gain * albedo * rd.AMBIENT_DN_PER_S * EXPOSURE, abs=0.3)
    with pytest.raises(ValueError):
        r.render(0.0, EXPOSURE, strobe_overlap_s=2 * EXPOSURE)


@pytest.fixture(scope="module")
def plant_renderer(rig):
    return StereoRenderer(PlantScene.generate(7), rig)


def test_plant_exposure_scales_and_saturates(plant_renderer):
    base = plant_renderer.render(0.4, EXPOSURE, noise_seed=1)
    double = plant_renderer.render(0.4, 2 * EXPOSURE, noise_seed=1)
    leaf = L.is_leaf(base.left.labels)
    g1, g2 = base.left.image[leaf][:, 1].astype(float), double.left.image[leaf][:, 1].astype(float)
    ok = g2 < 250  # unclipped in both
    assert 90 < np.median(g1) < 160  # a typical leaf is DN 100-150 at 0.3 ms
    assert g2[ok].mean() / g1[ok].mean() == pytest.approx(2.0, rel=0.02)
    ten = plant_renderer.render(0.4, 10 * EXPOSURE, noise_seed=1)
    assert (ten.left.image == 255).all(axis=2).mean() > 0.9
    assert (base.left.image == 255).any(axis=2).mean() < 0.01


def test_plant_render_truth_and_determinism(plant_renderer, rig):
    a = plant_renderer.render(1.0, EXPOSURE, noise_seed=5)
    b = StereoRenderer(PlantScene.generate(7), rig).render(1.0, EXPOSURE, noise_seed=5)
    c = plant_renderer.render(1.0, EXPOSURE, noise_seed=6)
    for va, vb, vc in ((a.left, b.left, c.left), (a.right, b.right, c.right)):
        assert va.image.tobytes() == vb.image.tobytes()
        assert va.depth.tobytes() == vb.depth.tobytes() and va.labels.tobytes() == vb.labels.tobytes()
        assert va.image.tobytes() != vc.image.tobytes() and va.depth.tobytes() == vc.depth.tobytes()
        assert va.image.dtype == np.uint8 and va.image.shape == (512, 640, 3)
        assert va.depth.dtype == np.float32 and va.labels.dtype == np.uint8
        assert np.all(np.isfinite(va.depth))  # the backdrop fills the view
        # the plant is all inside the image: no plant pixel on the border
        lab = va.labels
        border = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
        assert not np.any(L.is_plant(border))
    assert set(range(L.leaf(0), L.leaf(8))) | {L.STEM, L.POT, L.SOIL, L.TURNTABLE} <= set(np.unique(a.left.labels))
    # depth back-projected to the world and turned back by the angle lands on the labelled leaf's mesh
    scene = plant_renderer.scene
    wfl = rig.world_from_left
    h, w = a.left.depth.shape
    rays = rig.rays(0).reshape(h, w, 3)
    for i in range(8):
        m = a.left.labels == L.leaf(i)
        X = rays[m] * a.left.depth[m][:, None]
        p_t = (X @ wfl[:3, :3].T + wfl[:3, 3]) @ rot_z(1.0)  # = Rz(-angle) p_world
        leaf = next(s for s in scene.surfaces if s.label == L.leaf(i))
        dist, _ = cKDTree(leaf.vertices).query(p_t)
        assert dist.max() < leaf.max_edge()
