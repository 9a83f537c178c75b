"""Tests of the synthetic capture simulator (rawnerf.synth) and rawnerf-synth.

Small sizes throughout (captures of 128 x 96 mosaics, a few views), so the whole
file runs in well under a minute.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import colour
import colour_hdri
import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import binary_dilation
from rawnerf.cli.synth import main as synth_main
from rawnerf.rawio import RawnerfError, bin_bayer, cfa_to_binned_rgb, read_exr, read_raw, write_dng
from rawnerf.synth import (
    SCENE_NAMES,
    Exposure,
    Sensor,
    camera_from_fov,
    capture_files,
    look_at,
    make_capture,
    make_scene,
    plan_capture,
    preset_by_name,
    read_true_cameras,
    simulate_frame,
)
from rawnerf.synth.camera import (
    as_shot_neutral,
    binned_from_mosaic,
    camera_from_rec709_matrix,
    digitise,
    digitise_noise_free,
    exposure_scale,
    frame_metadata,
    mosaic_from_radiance,
    noise_profile,
    raw_image_from_dn,
    xyz_from_rec709_matrix,
)
from rawnerf.synth.geometry import binned_camera, make_box, make_quad, make_sphere
from rawnerf.synth.presets import Preset
from rawnerf.synth.geometry import PinholeCamera
from rawnerf.synth.render import render_geometry, render_radiance, render_sensor_radiance
from rawnerf.synth.rigs import ForwardFacingRig
from rawnerf.synth.scenes import FIRST_TRANSIENT_ID, Material, PointLight, Scene, SceneObject
from rawnerf.synth.textures import constant_texture

SMALL = {"width": 128, "height": 96, "test_views": 1}


def _small(name: str, **changes) -> Preset:
    return dataclasses.replace(preset_by_name(name), **{**SMALL, **changes})


@pytest.fixture(scope="module")
def scenes() -> dict[str, Scene]:
    """Every named scene, built once (a second or two each)."""
    return {name: make_scene(name) for name in SCENE_NAMES}


@pytest.fixture(scope="module")
def captures(tmp_path_factory, scenes) -> dict[str, Path]:
    """One small capture per preset, made once for the module."""
    root = tmp_path_factory.mktemp("captures")
    presets = {
        "dark-room": _small("dark-room", views=3),
        "hdr-bracket": _small("hdr-bracket", views=5),
        "orbit": _small("orbit", views=8),
        "transients": _small("transients", views=6, transients=2),
    }
    return {name: make_capture(root / name, p, seed=7, scene=scenes[p.scene]).out_dir for name, p in presets.items()}


def _manifest(path: Path) -> dict:
    return json.loads(capture_files(path).manifest.read_text())


def _flat_scene(objects: list[SceneObject]) -> Scene:
    rig = ForwardFacingRig(centre=(0.0, 0.0, 0.0), target=(0.0, 0.0, -1.0), radius_m=0.1)
    return Scene("test", "test scene", tuple(objects), (), np.full(3, 0.5, dtype=np.float32), rig)


def _grey(value: float = 0.5) -> Material:
    return Material(albedo=constant_texture((value, value, value)))


# --- geometry ---------------------------------------------------------------------------------


def _analytic_directions(camera) -> np.ndarray:
    """(H, W, 3) float64 world ray directions with unit camera depth, computed independently."""
    u = (np.arange(camera.width) + 0.5 - camera.cx) / camera.fx
    v = -(np.arange(camera.height) + 0.5 - camera.cy) / camera.fy
    cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], -np.ones((1, 1))), axis=-1)
    return cam @ camera.world_from_cam[:3, :3].T


def test_depth_of_a_plane_facing_the_camera_is_constant_and_ray_distance_is_z_over_cos():
    distance = 3.0
    scene = _flat_scene(
        [SceneObject("wall", 1, make_quad((0, 0, -distance), (1, 0, 0), (0, 1, 0), np.inf, np.inf), _grey())]
    )
    camera = camera_from_fov(64, 48, 70.0, np.eye(4))
    geo = render_geometry(scene, camera)
    np.testing.assert_allclose(geo.z, distance, rtol=1e-6)
    dirs = _analytic_directions(camera)
    cos = 1.0 / np.linalg.norm(dirs, axis=-1)  # angle between each ray and the optical axis
    np.testing.assert_allclose(geo.distance, distance / cos, rtol=1e-5)
    assert geo.distance.max() > 1.25 * distance  # the corners really are oblique
    assert np.all(geo.object_id == 1)


def test_depth_of_an_oblique_plane_from_a_turned_camera_matches_the_analytic_value():
    eye = np.array([0.3, -0.2, 1.0])
    camera = camera_from_fov(48, 36, 60.0, look_at(eye, (1.5, 0.4, -4.0)))
    scene = _flat_scene(
        [SceneObject("wall", 3, make_quad((0, 0, -3.0), (1, 0, 0), (0, 1, 0), np.inf, np.inf), _grey())]
    )
    geo = render_geometry(scene, camera)
    dirs = _analytic_directions(camera)
    t = (-3.0 - eye[2]) / dirs[..., 2]
    np.testing.assert_allclose(geo.z, t, rtol=1e-5)
    np.testing.assert_allclose(geo.distance, t * np.linalg.norm(dirs, axis=-1), rtol=1e-5)
    assert float(geo.z.max() - geo.z.min()) > 1.0


def test_sphere_and_box_depths_and_masks_match_the_analytic_intersection():
    sphere_c, radius = np.array([0.6, 0.2, -4.0]), 0.8  # partly behind the box
    scene = _flat_scene(
        [
            SceneObject("back", 1, make_quad((0, 0, -6.0), (1, 0, 0), (0, 1, 0), np.inf, np.inf), _grey()),
            SceneObject("ball", 2, make_sphere(sphere_c, radius), _grey()),
            # The camera looks from inside the box's x and y slabs: only its front face shows.
            SceneObject("box", 3, make_box((-0.1, 0.05, -2.5), (0.6, 0.6, 0.5)), _grey()),
        ]
    )
    camera = camera_from_fov(96, 72, 60.0, np.eye(4))
    geo = render_geometry(scene, camera)
    d = _analytic_directions(camera)
    # Ray-sphere from the origin: t^2 |d|^2 - 2 t d.c + |c|^2 - r^2 = 0, nearest root.
    a, b, c = (d * d).sum(-1), (d @ sphere_c), sphere_c @ sphere_c - radius**2
    disc = b * b - a * c
    on_ball = disc > 0
    t_ball = (b - np.sqrt(np.maximum(disc, 0))) / a
    # The box's front face z = -2.25 spans x in [-0.4, 0.2], y in [-0.25, 0.35].
    hx, hy = 2.25 * d[..., 0], 2.25 * d[..., 1]
    on_box = (np.abs(hx + 0.1) < 0.3) & (np.abs(hy - 0.05) < 0.3)
    interior = ~_edge_pixels(on_ball | on_box)  # pixel centres right at an outline may go either way
    expected_ids = np.where(on_box, 3, np.where(on_ball, 2, 1))
    assert np.array_equal(geo.object_id[interior], expected_ids[interior])
    np.testing.assert_allclose(geo.z[on_ball & interior & ~on_box], t_ball[on_ball & interior & ~on_box], rtol=1e-5)
    np.testing.assert_allclose(geo.z[on_box & interior], 2.25, rtol=1e-6)
    np.testing.assert_allclose(geo.z[expected_ids == 1], 6.0, rtol=1e-6)
    assert (on_ball & ~on_box).sum() > 100 and on_box.sum() > 50 and (on_ball & on_box).sum() > 20


def _edge_pixels(mask: np.ndarray) -> np.ndarray:
    edge = np.zeros_like(mask)
    edge[:-1] |= mask[:-1] != mask[1:]
    edge[1:] |= mask[:-1] != mask[1:]
    edge[:, :-1] |= mask[:, :-1] != mask[:, 1:]
    edge[:, 1:] |= mask[:, :-1] != mask[:, 1:]
    return edge


def test_binned_camera_halves_intrinsics_and_sees_the_same_depths():
    scene = _flat_scene(
        [SceneObject("wall", 1, make_quad((0, 0, -2.0), (1, 0, 0), (0, 1, 0), np.inf, np.inf), _grey())]
    )
    camera = camera_from_fov(64, 48, 50.0, look_at((0.2, 0.1, 0.5), (0.0, 0.0, -2.0)))
    half = binned_camera(camera)
    assert (half.width, half.height) == (32, 24)
    assert (half.fx, half.fy, half.cx, half.cy) == (camera.fx / 2, camera.fy / 2, camera.cx / 2, camera.cy / 2)
    full = render_geometry(scene, camera).z
    # Binned pixel centres are the shared corners of 2x2 full pixels: a plane's depth is
    # affine in the image, so the corner value is the mean of the four centres.
    corners = 0.25 * (full[0::2, 0::2] + full[1::2, 0::2] + full[0::2, 1::2] + full[1::2, 1::2])
    np.testing.assert_allclose(render_geometry(scene, half).z, corners, rtol=1e-3)


# --- colour and exposure ----------------------------------------------------------------------


def test_rec709_matrix_and_neutral_agree_with_colour():
    sensor = Sensor()
    oracle = colour.RGB_COLOURSPACES["ITU-R BT.709"].matrix_RGB_to_XYZ
    np.testing.assert_allclose(xyz_from_rec709_matrix(), oracle, atol=2e-4)
    cm = np.asarray(sensor.color_matrix)
    white = colour.xy_to_XYZ(colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"])
    expected = cm @ white
    np.testing.assert_allclose(as_shot_neutral(sensor), expected / expected.max(), rtol=1e-4)
    assert as_shot_neutral(sensor).max() == pytest.approx(1.0)
    # The DNG path (colour-hdri): the neutral is the D65 white, and inverting the
    # written ColorMatrix recovers XYZ of any Rec.709 colour (up to the white's scale).
    args = (6504, 6504, cm, cm, np.eye(3), np.eye(3), np.ones(3))
    xy = colour_hdri.camera_neutral_to_xy(as_shot_neutral(sensor), *args)
    np.testing.assert_allclose(xy, [0.3127, 0.3290], atol=2e-4)
    camera_from_xyz = colour_hdri.matrix_XYZ_to_camera_space(xy, *args)
    rgb = np.random.default_rng(0).uniform(0, 1, (20, 3))
    cam = rgb @ camera_from_rec709_matrix(sensor).T.astype(np.float64)
    xyz = cam @ np.linalg.inv(camera_from_xyz).T
    xyz /= (np.linalg.inv(camera_from_xyz) @ as_shot_neutral(sensor))[1]  # white -> Y = 1
    np.testing.assert_allclose(xyz, colour.RGB_to_XYZ(rgb, "ITU-R BT.709"), atol=5e-4)


def test_clean_signal_scales_exactly_with_shutter_iso_and_aperture():
    sensor = Sensor()
    radiance = np.random.default_rng(1).uniform(0, 1, (8, 10, 3)).astype(np.float32)
    base = Exposure(shutter_s=1 / 100, iso=200, f_number=4.0)
    ref = mosaic_from_radiance(radiance, sensor, [exposure_scale(sensor, base)] * 3)
    for changed, ratio in (
        (dataclasses.replace(base, shutter_s=1 / 50), 2.0),
        (dataclasses.replace(base, shutter_s=1 / 25), 4.0),
        (dataclasses.replace(base, iso=800), 4.0),
        (dataclasses.replace(base, f_number=2.0), 4.0),
    ):
        assert exposure_scale(sensor, changed) == pytest.approx(ratio * exposure_scale(sensor, base), rel=1e-12)
        out = mosaic_from_radiance(radiance, sensor, [exposure_scale(sensor, changed)] * 3)
        assert np.array_equal(out, ratio * ref)  # powers of two scale float32 exactly
    assert exposure_scale(sensor, base) == pytest.approx(sensor.sensitivity * 0.01 * 2 / 16)


def test_bracketed_frames_scale_by_their_stops_times_the_hidden_miscalibration(scenes):
    preset = _small("hdr-bracket", views=3, width=32, height=24, test_views=0)
    plan = plan_capture(preset, seed=3, scene=scenes["room"])
    first = simulate_frame(plan, plan.frames[0])
    k0 = np.asarray(plan.frames[0].exposure.miscalibration)
    k1 = np.asarray(plan.frames[1].exposure.miscalibration)
    assert np.array_equal(k0, np.ones(3))  # frame 0 is the reference
    assert np.all(np.abs(k1 - 1) <= preset.miscalibration) and np.any(k1 != 1)
    assert plan.frames[1].exposure.shutter_s == 4 * plan.frames[0].exposure.shutter_s
    assert plan.frames[0].camera.world_from_cam is not plan.frames[1].camera.world_from_cam
    # Same pose needed for a pixel-wise ratio: re-simulate frame 1's exposure at frame 0's pose.
    same_pose = dataclasses.replace(plan.frames[1], camera=plan.frames[0].camera, transient=None)
    moved = simulate_frame(plan, same_pose)
    ratio = moved.camera_rgb / first.camera_rgb
    ok = first.camera_rgb > 1e-4
    for c in range(3):
        np.testing.assert_allclose(ratio[..., c][ok[..., c]], 4 * k1[c], rtol=1e-5)
    np.testing.assert_allclose(moved.rec709, 4 * first.rec709, rtol=1e-6)  # nominal, no miscalibration


# --- noise ------------------------------------------------------------------------------------


@pytest.mark.parametrize("iso", [100, 3200, 12800])
def test_noise_mean_and_variance_match_the_written_noise_profile(tmp_path, iso):
    sensor = Sensor(cfa_pattern="GBRG")
    levels = [0.002, 0.02, 0.1, 0.4, 0.7]
    side = 384
    # Flat fields side by side, one column band per signal level.
    signal = np.repeat(np.asarray(levels, dtype=np.float32), 64)[None, :]
    signal = np.ascontiguousarray(np.broadcast_to(signal, (side, signal.shape[1])))
    dn = digitise(signal, sensor, iso, np.random.default_rng(iso))
    meta = frame_metadata(sensor, Exposure(1 / 100, iso, 4.0), 35.0)
    write_dng(tmp_path / "flat.dng", raw_image_from_dn(dn, sensor, meta))
    raw = read_raw(tmp_path / "flat.dng")
    np.testing.assert_allclose(raw.metadata.noise_profile, noise_profile(sensor, iso), rtol=1e-12)
    black = np.tile(raw.black_level, (side // 2, signal.shape[1] // 2))
    x = (raw.cfa.astype(np.float64) - black) / (raw.white_level - black)
    width = signal.shape[1] // len(levels)
    channels = np.tile(np.array([[1, 2], [0, 1]]), (side // 2, signal.shape[1] // 2))  # GBRG
    for i, level in enumerate(levels):
        band = x[:, i * width : (i + 1) * width]
        band_c = channels[:, i * width : (i + 1) * width]
        for c in range(3):
            s, o = raw.metadata.noise_profile[c]
            values = band[band_c == c]
            var = s * level + o
            assert abs(values.mean() - level) < 4 * np.sqrt(var / values.size)
            # The sample variance of n normal-ish values has relative std sqrt(2 / n) (~1.8 % here).
            assert values.var() == pytest.approx(var, rel=4 * np.sqrt(2 / values.size))


def test_noise_grows_with_iso_as_the_profile_says():
    sensor = Sensor()
    s100, o100 = noise_profile(sensor, 100)[1]
    s6400, o6400 = noise_profile(sensor, 6400)[1]
    assert s6400 == pytest.approx(64 * s100)  # shot noise scale follows the gain
    assert o6400 > 100 * o100  # pre-gain read noise dominates at high ISO


def test_average_of_many_noisy_binned_frames_converges_to_the_clean_ground_truth():
    sensor = Sensor(cfa_pattern="BGGR")
    radiance = np.random.default_rng(5).uniform(0.02, 0.6, (24, 32, 3)).astype(np.float32)
    scale = exposure_scale(sensor, Exposure(1 / 30, 1600, 2.8))
    signal = mosaic_from_radiance(radiance, sensor, [scale] * 3)
    truth = binned_from_mosaic(signal, sensor.cfa_pattern)
    assert 0.01 < truth.mean() < 0.9 and truth.max() < 1
    black = np.asarray(sensor.black_level, dtype=np.float32)
    draws = 300
    total = np.zeros_like(truth, dtype=np.float64)
    for k in range(draws):
        dn = digitise(signal, sensor, 1600, np.random.default_rng(1000 + k))
        total += cfa_to_binned_rgb(dn, sensor.cfa_pattern, black, sensor.white_level)[0]
    mean = total / draws
    s, o = noise_profile(sensor, 1600)[1]
    sigma = np.sqrt((s * truth + o) / draws)
    sigma[..., 1] /= np.sqrt(2)  # binned green averages two sites
    z = (mean - truth) / sigma
    assert abs(z.mean()) < 0.1 and 0.85 < z.std() < 1.15
    # Without noise the binned raw is the ground truth up to rounding to whole DN.
    exact = cfa_to_binned_rgb(digitise_noise_free(signal, sensor), sensor.cfa_pattern, black, sensor.white_level)[0]
    np.testing.assert_allclose(exact, truth, atol=0.5 / (sensor.white_level - black.max()))


# --- captures ---------------------------------------------------------------------------------


def test_capture_writes_every_documented_file(captures):
    root = captures["dark-room"]
    m = _manifest(root)
    assert m["preset"] == "dark-room" and m["seed"] == 7 and len(m["frames"]) == 3 and len(m["test_frames"]) == 1
    for entry in m["frames"] + m["test_frames"]:
        for rel in entry["files"].values():
            assert (root / rel).is_file(), rel
    files = capture_files(root)
    # The layout the rawnerf.synth.capture docstring documents (every reader asks capture_files for it).
    assert files.view("TEST_0000", "test").depth_z == root / "ground_truth" / "test" / "TEST_0000_depth_z.exr"
    assert files.view("IMG_0002").transient_mask == root / "ground_truth" / "train" / "IMG_0002_transient_mask.png"
    assert (files.manifest, files.cameras, files.raw("IMG_0001")) == (root / "capture.json", root / "ground_truth" / "cameras.json", root / "raw" / "IMG_0001.dng")
    assert sorted(p.name for p in files.raw_folder.iterdir()) == ["IMG_0000.dng", "IMG_0001.dng", "IMG_0002.dng"]
    assert Image.open(files.jpeg("IMG_0001")).size == (64, 48)
    cams = read_true_cameras(root)
    assert cams.mosaic.width == 128 and cams.binned.width == 64
    assert cams.binned.fx == pytest.approx(cams.mosaic.fx / 2)
    assert [v.split for v in cams.frames + cams.test_frames] == ["train"] * 3 + ["test"]
    assert not any(files.raw_folder.glob("TEST_*"))  # held-out views have no raw
    depth, _ = read_exr(files.view("TEST_0000", "test").depth_z)
    assert depth.shape == (48, 64, 3) and depth.min() > 0.5
    ids = np.asarray(Image.open(files.view("IMG_0000").object_ids))
    names = {o["id"]: o["name"] for o in m["objects"]}
    assert ids.shape == (48, 64) and set(np.unique(ids).tolist()) <= set(names)
    miscal = json.loads(files.miscalibration.read_text())
    assert miscal["frames"]["IMG_0000"] == [1.0, 1.0, 1.0]


def test_raw_metadata_round_trips_through_rawio(captures, scenes):
    root = captures["transients"]
    plan = plan_capture(_small("transients", views=6, transients=2), seed=7, scene=scenes["room"])
    sensor = plan.preset.sensor
    frame = plan.frames[1]
    raw = read_raw(capture_files(root).raw(frame.name))
    assert np.array_equal(raw.cfa, simulate_frame(plan, frame).dn)  # margins cropped exactly
    assert raw.cfa_pattern == sensor.cfa_pattern == "GBRG"
    np.testing.assert_array_equal(raw.black_level, np.asarray(sensor.black_level, dtype=np.float32))
    assert raw.white_level == sensor.white_level
    m = raw.metadata
    assert m.exposure_time_s == pytest.approx(frame.exposure.shutter_s, rel=1e-9)
    assert m.iso == frame.exposure.iso and m.f_number == pytest.approx(frame.exposure.f_number)
    assert (m.make, m.model) == (sensor.make, sensor.model)
    np.testing.assert_allclose(m.as_shot_neutral, as_shot_neutral(sensor), rtol=1e-5)
    np.testing.assert_allclose(m.color_matrix_1, np.asarray(sensor.color_matrix), atol=1e-6)
    assert m.calibration_illuminant_1 == 21 and m.color_matrix_2 is None
    np.testing.assert_allclose(m.noise_profile, noise_profile(sensor, frame.exposure.iso), rtol=1e-12)
    assert m.focal_length_mm == pytest.approx(frame.camera.fx * 36.0 / 128)


def test_binned_raw_of_a_capture_matches_its_ground_truth_within_the_noise(captures):
    root = captures["orbit"]
    m = _manifest(root)
    for entry in m["frames"][:3]:
        raw = read_raw(root / entry["files"]["raw"])
        binned, saturated = bin_bayer(raw)
        truth, attrs = read_exr(root / entry["files"]["camera_rgb"])
        s, o = np.asarray(raw.metadata.noise_profile).T
        var = s * truth + o
        var[..., 1] /= 2
        ok = ~saturated & (truth < 0.95).all(-1)
        z = ((binned - truth) / np.sqrt(var))[ok]
        assert abs(z.mean()) < 0.05 and 0.9 < z.std() < 1.1
        assert float(attrs["ExposureTime"]) == pytest.approx(entry["shutter_s"])


def test_rec709_ground_truth_is_the_camera_ground_truth_developed(captures, scenes):
    # On a uniform surface the sites' sampling offsets do not matter: exact up to rounding.
    wall = SceneObject("wall", 1, make_quad((0, 0, -2.0), (1, 0, 0), (0, 1, 0), np.inf, np.inf), _grey(0.3))
    tinted = dataclasses.replace(wall, material=Material(albedo=constant_texture((0.6, 0.3, 0.1))))
    preset = _small("orbit", views=1, width=16, height=12, test_views=1)
    plan = plan_capture(preset, seed=0, scene=scenes["tabletop"])
    for obj in (wall, tinted):
        plan = dataclasses.replace(plan, scene=_flat_scene([obj]))
        view = simulate_frame(
            plan, dataclasses.replace(plan.test_frames[0], camera=camera_from_fov(16, 12, 40.0, np.eye(4)))
        )
        developed = view.camera_rgb @ np.linalg.inv(camera_from_rec709_matrix(preset.sensor)).T
        np.testing.assert_allclose(developed, view.rec709, rtol=1e-5)
        expected = 0.5 * obj.material.albedo.texels[0] * exposure_scale(preset.sensor, plan.test_frames[0].exposure)
        np.testing.assert_allclose(view.rec709, np.broadcast_to(expected, view.rec709.shape), rtol=1e-6)
    # On a textured capture they agree on average away from the tiny, 1000x brighter
    # lamps (and the lens PSF's glow round them, a few pixels); R and B are each read
    # at one site of the 2x2 tile, so edges leave ~1 %.
    root = captures["orbit"]
    m = _manifest(root)
    entry = m["test_frames"][0]
    cam, _ = read_exr(root / entry["files"]["camera_rgb"])
    rec, _ = read_exr(root / entry["files"]["rec709"])
    ids = np.asarray(Image.open(root / entry["files"]["object_ids"]))
    lamps = np.isin(ids, [o["id"] for o in m["objects"] if o["name"].startswith("lamp")])
    away = ~binary_dilation(lamps, iterations=3)
    developed = cam @ np.linalg.inv(camera_from_rec709_matrix(Sensor())).T
    np.testing.assert_allclose(developed[away].mean(0), rec[away].mean(0), rtol=0.03)


def test_previews_are_brightened_and_blown_lights_are_white(captures):
    root = captures["dark-room"]
    m = _manifest(root)
    entry = m["frames"][0]
    preview = np.asarray(Image.open(root / entry["files"]["jpg"])).astype(np.float64)
    linear = np.where(preview / 255 <= 0.04045, preview / 255 / 12.92, ((preview / 255 + 0.055) / 1.055) ** 2.4)
    luminance = linear @ [0.2126, 0.7152, 0.0722]
    assert 0.1 < luminance.mean() < 0.3  # a ~2 % signal lifted to about mid grey
    _, saturated = bin_bayer(read_raw(root / entry["files"]["raw"]))
    core = (
        saturated
        & np.roll(saturated, 1, 0)
        & np.roll(saturated, -1, 0)
        & np.roll(saturated, 1, 1)
        & np.roll(saturated, -1, 1)
    )
    assert core.any()
    assert np.all(preview[core].min(axis=-1) > 200)  # white, not the magenta of unbalanced clipping


def test_dark_room_is_high_iso_dim_and_very_noisy(captures):
    root = captures["dark-room"]
    m = _manifest(root)
    for entry in m["frames"]:
        assert 6400 <= entry["iso"] <= 25600
        assert 0.005 < entry["mean_signal"] < 0.06
        assert entry["saturated_fraction"] > 0  # the small lamps blow out
    raw = read_raw(root / m["frames"][0]["files"]["raw"])
    truth, _ = read_exr(root / m["frames"][0]["files"]["camera_rgb"])
    s, o = raw.metadata.noise_profile[1]
    median = float(np.median(truth[..., 1]))
    assert np.sqrt(s * median + o) / median > 0.25  # SNR below 4 at the median green
    assert raw.metadata.iso == m["frames"][0]["iso"]
    assert (raw.cfa.shape, m["settings"]["sensor"]["margins"]) == ((96, 128), [8, 12, 4, 6])


def test_hdr_bracket_spans_the_stops_and_only_long_frames_saturate_at_the_lights(captures):
    root = captures["hdr-bracket"]
    m = _manifest(root)
    lights = {o["id"] for o in m["objects"] if o["name"].startswith(("lamp", "window"))}
    shutters, lit_saturated = [], []
    for entry in m["frames"]:
        raw = read_raw(root / entry["files"]["raw"])
        shutters.append(raw.metadata.exposure_time_s)
        _, saturated = bin_bayer(raw)
        ids = np.asarray(Image.open(root / entry["files"]["object_ids"]))
        on_lights = np.isin(ids, list(lights))
        assert on_lights.sum() > 10
        lit_saturated.append(float(saturated[on_lights].mean()))
    assert np.log2(max(shutters) / min(shutters)) >= 6
    assert max(shutters) >= 1.0
    shortest, longest = int(np.argmin(shutters)), int(np.argmax(shutters))
    assert lit_saturated[shortest] == 0.0  # the lights are held in the shortest frame
    assert lit_saturated[longest] > 0.5
    truth, _ = read_exr(root / m["frames"][longest]["files"]["camera_rgb"])
    assert truth.max() > 20  # the ground truth is not clipped


def test_orbit_views_circle_the_scene_over_360_degrees_looking_at_its_centre(captures):
    cams = read_true_cameras(captures["orbit"])
    centre = np.array([0.0, 0.45, 0.0])
    poses = np.array([v.world_from_cam for v in cams.frames])
    eyes = poses[:, :3, 3] - centre
    angles = np.sort(np.degrees(np.arctan2(eyes[:, 0], eyes[:, 2])) % 360)
    gaps = np.diff(np.concatenate([angles, angles[:1] + 360]))
    assert gaps.max() == pytest.approx(360 / len(poses), rel=1e-6)
    for pose, eye in zip(poses, eyes, strict=True):
        forward = -pose[:3, 2]
        miss = np.linalg.norm(np.cross(forward, -eye)) / np.linalg.norm(eye)
        assert miss < 1e-9  # the optical axis passes through the centre
    test_eyes = np.array([v.world_from_cam for v in cams.test_frames])[:, :3, 3]
    assert np.min(np.linalg.norm(test_eyes[:, None] - poses[None, :, :3, 3], axis=-1)) > 0.1


def test_each_transient_is_seen_in_exactly_one_frame_with_its_mask(captures):
    root = captures["transients"]
    m = _manifest(root)
    transient_ids = [o["id"] for o in m["objects"] if o["transient"]]
    assert len(transient_ids) == 2 and all(i >= FIRST_TRANSIENT_ID for i in transient_ids)
    seen = {i: [] for i in transient_ids}
    for entry in m["frames"] + m["test_frames"]:
        ids = np.asarray(Image.open(root / entry["files"]["object_ids"]))
        assert not np.any((ids >= FIRST_TRANSIENT_ID) & ~np.isin(ids, transient_ids))
        for i in transient_ids:
            if np.any(ids == i):
                seen[i].append(entry["name"])
        mask_file = entry["files"].get("transient_mask")
        assert (mask_file is not None) == (entry["transient_id"] is not None)
        if mask_file:
            mask = np.asarray(Image.open(root / mask_file))
            assert np.array_equal(mask == 255, ids == entry["transient_id"])
            assert 0.05 < entry["transient_pixels"] / ids.size < 0.6
    assert all(len(frames) == 1 for frames in seen.values()), seen


def test_same_seed_gives_identical_files_and_another_seed_differs(tmp_path, scenes):
    preset = _small("transients", views=2, transients=1, width=48, height=32, miscalibration=0.1)

    def digest(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    a = digest(make_capture(tmp_path / "a", preset, seed=11, threads=1).out_dir)  # builds its own scene
    b = digest(make_capture(tmp_path / "b", preset, seed=11, threads=2, scene=scenes["room"]).out_dir)
    c = digest(make_capture(tmp_path / "c", preset, seed=12, scene=scenes["room"]).out_dir)
    assert a == b and len(a) > 10
    assert a["raw/IMG_0000.dng"] != c["raw/IMG_0000.dng"]


def test_a_frame_does_not_depend_on_how_many_frames_there_are(scenes):
    small = plan_capture(
        _small("hdr-bracket", views=2, width=32, height=24, test_views=0), seed=5, scene=scenes["room"]
    )
    large = plan_capture(
        _small("hdr-bracket", views=4, width=32, height=24, test_views=0), seed=5, scene=scenes["room"]
    )
    assert small.frames[1].exposure == large.frames[1].exposure  # miscalibration included
    # Noise too: the same frame at the same pose digitises identically.
    frame = dataclasses.replace(large.frames[1], camera=small.frames[1].camera)
    assert np.array_equal(simulate_frame(small, small.frames[1]).dn, simulate_frame(large, frame).dn)


# --- the command ------------------------------------------------------------------------------


def test_cli_writes_a_capture_and_refuses_a_non_empty_directory(tmp_path, capsys):
    out = tmp_path / "cap"
    args = [
        str(out),
        "--scene",
        "orbit",
        "--views",
        "2",
        "--test-views",
        "0",
        "--width",
        "32",
        "--height",
        "24",
        "--iso",
        "1600",
        "--cfa-pattern",
        "GRBG",
        "--margins",
        "1",
        "2",
        "3",
        "4",
        "--no-jpeg",
    ]
    with pytest.raises(SystemExit) as exit_info:
        synth_main(args)
    assert exit_info.value.code == 0
    assert "wrote" in capsys.readouterr().out
    raw = read_raw(capture_files(out).raw("IMG_0001"))
    assert (raw.cfa.shape, raw.cfa_pattern, raw.metadata.iso) == ((24, 32), "GRBG", 1600)
    assert not capture_files(out).jpeg_folder.exists()
    with pytest.raises(SystemExit) as exit_info:
        synth_main(args)
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert "not empty" in err and "--overwrite" in err and "\n" not in err
    with pytest.raises(SystemExit) as exit_info:
        synth_main([*args, "--overwrite", "--views", "1"])
    assert exit_info.value.code == 0
    assert sorted(p.name for p in capture_files(out).raw_folder.iterdir()) == ["IMG_0000.dng"]


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--width", "63"], "width must be even"),
        (["--shutter", "-1"], "shutter must be positive"),
        (["--transients", "9"], "transients must be between"),
    ],
)
def test_cli_reports_bad_options_on_one_line(tmp_path, capsys, option, message):
    with pytest.raises(SystemExit) as exit_info:
        synth_main([str(tmp_path / "x"), "--scene", "dark-room", "--views", "2", *option])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not (tmp_path / "x").exists()


def test_unknown_preset_is_a_rawnerf_error():
    with pytest.raises(RawnerfError, match="dark-room"):
        preset_by_name("daylight")


def test_a_lamp_lights_a_wall_like_a_lambertian_emitter_of_its_radiance():
    # A lamp of radiance L and radius r lights a facing white wall at distance d with
    # L r^2 / d^2 (its solid angle), as a Lambertian emitter must.
    radiance, r, d = 100.0, 0.05, 2.0
    wall = SceneObject("wall", 1, make_quad((0, 0, -d), (1, 0, 0), (0, 1, 0), np.inf, np.inf), _grey(1.0))
    light = PointLight("lamp", np.zeros(3), np.full(3, radiance * np.pi * r**2, dtype=np.float32))
    scene = dataclasses.replace(_flat_scene([wall]), lights=(light,), ambient=np.zeros(3, dtype=np.float32))
    camera = camera_from_fov(16, 16, 10.0, look_at((0, 0, 0.001), (0, 0, -1)))
    centre = render_radiance(scene, camera)[8, 8]
    np.testing.assert_allclose(centre, radiance * r**2 / d**2, rtol=2e-3)


# --- how a site collects light ---------------------------------------------------------------


def _edge_scene(edge_x: float, depth: float) -> Scene:
    """A unit emitter filling x > edge_x at z = -depth, nothing elsewhere."""
    half = 50.0
    quad = make_quad((edge_x + half, 0.0, -depth), (1, 0, 0), (0, 1, 0), half, half)
    glow = Material(albedo=None, emission=np.ones(3, dtype=np.float32))
    return dataclasses.replace(_flat_scene([SceneObject("glow", 1, quad, glow)]), ambient=np.zeros(3, dtype=np.float32))


_SQUARE_CAMERA = PinholeCamera(16.0, 16.0, 8.0, 8.0, 16, 16, np.eye(4))


def test_a_site_integrates_the_light_over_its_footprint():
    # The edge crosses column 8 at 0.4 of its width: a site averaging 5 x 5 rays over its
    # footprint sees 3/5 of it lit (the rays at 0.5, 0.7, 0.9), where its centre ray says 1.
    depth = 2.0
    scene = _edge_scene((8 + 0.4 - 8.0) / 16.0 * depth, depth)
    point = render_sensor_radiance(scene, _SQUARE_CAMERA, site_samples=1)
    np.testing.assert_array_equal(point, render_radiance(scene, _SQUARE_CAMERA))
    area = render_sensor_radiance(scene, _SQUARE_CAMERA, site_samples=5)
    np.testing.assert_allclose(area[:, 8, 0], 0.6, atol=1e-6)
    np.testing.assert_array_equal(point[:, 8, 0], 1.0)
    np.testing.assert_array_equal(area[:, :8], 0.0)
    np.testing.assert_array_equal(area[:, 9:], 1.0)


def test_the_lens_psf_spreads_an_edge_and_keeps_the_light():
    depth = 2.0
    scene = _edge_scene(0.0, depth)  # the edge on the boundary between columns 7 and 8
    sharp = render_sensor_radiance(scene, _SQUARE_CAMERA, site_samples=2)
    widths, totals = [], []
    for sigma in (0.5, 1.0, 2.0):
        soft = render_sensor_radiance(scene, _SQUARE_CAMERA, site_samples=2, psf_sigma=sigma)
        row = soft[8, :, 0].astype(np.float64)
        assert np.all(np.diff(row) >= -1e-7) and 0 < row[7] < 0.5 < row[8] < 1
        np.testing.assert_allclose(row[7] + row[8], 1.0, atol=1e-6)  # symmetric about the edge
        widths.append(int(np.sum((row > 0.1) & (row < 0.9))))
        totals.append(float(soft[:, 2:14].sum()))
    assert widths[0] <= widths[1] < widths[2]
    # The margin rendered round the frame lets light blur in from outside it: the
    # columns away from the frame's border hold as much light as without a PSF.
    np.testing.assert_allclose(totals, float(sharp[:, 2:14].sum()), rtol=1e-5)
