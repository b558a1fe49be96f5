"""The scenes' second look (hil_sim/looks.py): it differs from the main look, and the main look is unchanged."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from protocol import labels as L

# sha1 (12 hex digits) of the left and right images and the left labels of the small renders below, made by the
# generators before they had a look: the main look must stay bit-identical
MAIN_RENDERS = {"canopy": "9533fa4891a2", "turntable": "66c92dd716fa", "seedling": "24bc1de8c239",
                "field": "354903753c1a"}


def _scene_and_render(kind: str, look: str | None = None):
    """(scene, StereoRender) of a small, fast scene of the kind; look None: the generator's default."""
    from hil_sim import canopy as C
    from hil_sim.field import FieldScene
    from hil_sim.optics import SimStereoRig
    from hil_sim.render import StereoRenderer
    from hil_sim.scene import PlantScene
    from hil_sim.seedlings import SeedlingScene, seedling_rig

    kw = {} if look is None else {"look": look}
    if kind == "canopy":
        scene = C.CanopyScene.generate(3, lai=0.6, **kw)
        rig = C.nadir_rig(96, 80, scene.params["camera_height_m"])
        return scene, StereoRenderer(scene, rig).render(0.0, C.exposure_for_white_level(400, scene),
                                                        strobe_overlap_s=0.0, noise_seed=3)
    if kind == "turntable":
        scene = PlantScene.generate(3, n_leaves=3, **kw)
        return scene, StereoRenderer(scene, SimStereoRig.default(width=96, height=80)).render(0.3, 3e-4, noise_seed=3)
    if kind == "seedling":
        scene = SeedlingScene.generate(3, n_leaves=2, **kw)
        return scene, StereoRenderer(scene, seedling_rig(122, 102)).render(0.0, 7e-5, noise_seed=3)
    scene = FieldScene.generate(3, n_plants=2, wind_m_s=2.0, **kw)
    rig = SimStereoRig.field_side_view(width=96, height=80)
    return scene, StereoRenderer(scene, rig).render(0.0, 3e-4, noise_seed=3, rig_offset_m=(0.1, 0, 0),
                                                    surfaces=scene.at_time(0.5))


def _digest(out) -> str:
    data = out.left.image.tobytes() + out.right.image.tobytes() + out.left.labels.tobytes()
    return hashlib.sha1(data).hexdigest()[:12]


KINDS = tuple(MAIN_RENDERS)


@pytest.fixture(scope="module")
def renders():
    return {(k, look): _scene_and_render(k, None if look == "main" else look)
            for k in KINDS for look in ("main", "second")}


@pytest.mark.parametrize("kind", KINDS)
def test_main_look_is_unchanged(renders, kind):
    assert _digest(renders[kind, "main"][1]) == MAIN_RENDERS[kind]  # the default look


@pytest.mark.parametrize("kind", KINDS)
def test_second_look_changes_leaf_and_soil_colours(renders, kind):
    main, second = renders[kind, "main"][0], renders[kind, "second"][0]

    def mean_colour(scene, which):
        return np.mean([s.texture.reshape(-1, 3).mean(axis=0) for s in scene.surfaces if which(s.label)], axis=0)

    for which in (L.is_leaf, lambda lab: lab == L.SOIL):
        a, b = mean_colour(main, which), mean_colour(second, which)
        assert np.abs(a - b).max() > 0.03, (kind, a, b)
    assert second.params["look"] == "second" and "look" not in main.params


@pytest.mark.parametrize("kind", KINDS)
def test_second_look_camera_differs_and_keeps_geometry(renders, kind):
    (_, a), (_, b) = renders[kind, "main"], renders[kind, "second"]
    diff = np.abs(a.left.image.astype(int) - b.left.image.astype(int))
    assert diff.mean() > 5
    # the right camera is brighter than the left in the second look only (same scene, so compare the ratio)
    ratio = lambda r: r.right.image.mean() / max(r.left.image.mean(), 1e-6)
    assert ratio(b) > ratio(a) * 1.02


def test_second_look_leaf_shapes():
    from hil_sim import canopy as C
    from hil_sim import looks
    from hil_sim.scene import _outline

    s = np.linspace(0, 1, 401)
    main, second = C._outline(s), looks.canopy_outline(s)
    assert abs(C._outline(np.linspace(0, 1, 2001)).mean() - looks.CANOPY_STRAP_MEAN) < 1e-12
    assert abs(main.mean() - second.mean()) < 1e-3  # the same blade area ...
    assert s[np.argmax(second)] < 0.4 and second[240] < 0.8 * second.max()  # ... widest near the base, tapering
    assert main[240] == main.max()  # where the main strap is still parallel-sided
    serrated = looks.obovate_serrated_outline(s)
    assert serrated.max() <= 1.0 + 1e-9 and np.abs(np.diff(np.sign(np.diff(serrated)))).sum() > 10  # teeth
    assert np.abs(np.diff(np.sign(np.diff(_outline(s, "lanceolate"))))).sum() <= 2  # smooth


def test_second_look_seedling_teeth_are_coarser():
    from hil_sim.seedlings import blade_outline

    def teeth(look):  # the margin's largest departure from a smooth blade over the middle, per half-width
        out = []
        for seed in range(5):
            o = blade_outline(np.random.default_rng(seed), "round", 0.06, holes=False, look=look)["outer"]
            x, y = o[: len(o) // 2, 0] / 0.06, np.abs(o[: len(o) // 2, 1])
            m = (x > 0.3) & (x < 0.7)
            out.append(np.abs(y[m] - np.polyval(np.polyfit(x[m], y[m], 4), x[m])).max() / y[m].max())
        return float(np.mean(out))

    assert teeth("second") > 2.5 * teeth("main")


def test_camera_look_ranges_and_bad_look():
    from hil_sim import looks
    from hil_sim.canopy import CanopyScene

    for seed in range(20):
        c = looks.CameraLook.second(seed)
        # beyond the row network's augmentation and the segmenters' appearance randomisation
        assert c.gains[0] > 1.38 and c.gains[2] < 0.72 and c.gamma > 1.45
        assert c.blur_sigma_px > 1.6 and c.noise_dn > 8 and c.right_gain > 1.08
        assert looks.canopy_light(seed)["sun_elevation_deg"] < 25  # below every training render's sun
    with pytest.raises(ValueError, match="look 'third'"):
        CanopyScene.generate(0, look="third")


def test_second_look_maize_blades_are_broader_on_the_same_midribs():
    from hil_sim import looks
    from hil_sim.field import FieldScene

    main, second = (FieldScene.generate(3, n_plants=3, look=look) for look in ("main", "second"))
    for p, q in zip(main.plants, second.plants):
        for a, b in zip(p.leaves, q.leaves):
            assert (a.node_height, a.azimuth_deg, a.leaf_angle_deg) == (b.node_height, b.azimuth_deg, b.leaf_angle_deg)
            assert b.width >= min(1.39 * a.width, looks.MAIZE_MAX_WIDTH_M - 1e-9) and b.cup >= looks.MAIZE_CUP[0] > a.cup
