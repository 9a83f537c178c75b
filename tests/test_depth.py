"""Depth scoring and the semi-global-matching stereo baseline (bench.depth_maps)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from skimage.metrics import structural_similarity

from rawnerf.dataset.format import Manifest, load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.isp.stages import linear_to_display_codes
from bench.depth_maps import (
    depth_errors,
    developed_8bit,
    exposure_for,
    opencv_cam_from_world,
    opencv_camera_matrix,
    rectify_pair,
    scene_scale,
    stereo_depth_sgm,
    stereo_partner,
)
from rawnerf.poses.cameras import Intrinsics, Similarity
from rawnerf.poses.conventions import opengl_to_opencv
from rawnerf.rawio import RawnerfError, read_exr
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.files import capture_files
from rawnerf.synth.geometry import PinholeCamera, camera_from_fov, look_at
from rawnerf.synth.presets import preset_by_name
from rawnerf.synth.render import render_geometry, render_radiance
from rawnerf.synth.scenes import Scene, make_scene

# --- depth_errors ----------------------------------------------------------------------------


def test_depth_errors_exact_on_a_hand_computed_case() -> None:
    truth = np.full((8, 8), 2.0)
    truth[7, 0] = 0.0  # a ray that hit nothing: not scored
    est = truth.copy()
    est[0, :4] = 2.5  # four errors of +0.5
    est[1, 0] = 1.0  # one of -1
    est[7, 7] = np.nan  # one hole
    e = depth_errors(est, truth)
    # 63 scored pixels, 62 with an estimate: |err| sums to 3, err^2 to 2.
    assert e["pixels"] == 63
    assert e["coverage"] == pytest.approx(62 / 63, abs=1e-15)
    assert e["mae"] == pytest.approx(3 / 62, abs=1e-15)
    assert e["rmse"] == pytest.approx(np.sqrt(2 / 62), abs=1e-15)
    valid = np.ones((8, 8), bool)
    valid[0] = False  # leaves 55 scored pixels, 54 with an estimate, one error of -1
    e = depth_errors(est, truth, valid)
    assert (e["pixels"], e["coverage"]) == (55, pytest.approx(54 / 55, abs=1e-15))
    assert (e["mae"], e["rmse"]) == (pytest.approx(1 / 54, abs=1e-15), pytest.approx(np.sqrt(1 / 54), abs=1e-15))


def test_depth_errors_ssim_on_a_step_by_hand() -> None:
    # A depth step 1 m | 3 m and an estimate 0.5 m too far everywhere: variances and
    # covariance agree, so SSIM is its luminance term (2 mx my + C1) / (mx^2 + my^2 + C1)
    # with C1 = (0.01 * 2)^2 and 7 x 7 window means; a window at column c holds
    # k = clip(c - 6, 0, 7) columns of the 3 m side. The mean is over columns 3..16.
    truth = np.ones((20, 20))
    truth[:, 10:] = 3.0
    est = truth + 0.5
    c1 = (0.01 * 2.0) ** 2
    k = np.clip(np.arange(3, 17) - 6, 0, 7)
    my = 1.0 + 2.0 * k / 7.0
    mx = my + 0.5
    expected = float(np.mean((2 * mx * my + c1) / (mx**2 + my**2 + c1)))
    e = depth_errors(est, truth)
    assert e["ssim"] == pytest.approx(expected, rel=1e-9)
    assert e["ssim"] == pytest.approx(structural_similarity(est, truth, data_range=2.0), rel=1e-12)
    assert (e["mae"], e["rmse"], e["coverage"]) == (pytest.approx(0.5), pytest.approx(0.5), 1.0)
    # Holes inside a plateau are filled from their own map's nearest values: SSIM stays 1.
    holed = truth.copy()
    holed[5:8, 2:5] = np.nan
    holed[12:15, 14:17] = np.nan
    e = depth_errors(holed, truth)
    assert e["ssim"] == pytest.approx(1.0, abs=1e-12)
    assert (e["mae"], e["coverage"]) == (0.0, pytest.approx(1 - 18 / 400))


def test_depth_errors_rejects_bad_input() -> None:
    good = np.ones((10, 10))
    with pytest.raises(RawnerfError, match="same shape"):
        depth_errors(good, np.ones((10, 11)))
    with pytest.raises(RawnerfError, match="same shape"):
        depth_errors(np.ones((10, 10, 1)), np.ones((10, 10, 1)))
    with pytest.raises(RawnerfError, match="bool map"):
        depth_errors(good, good, np.ones((10, 9), bool))
    with pytest.raises(RawnerfError, match="SSIM window"):
        depth_errors(np.ones((5, 10)), np.ones((5, 10)))
    with pytest.raises(RawnerfError, match="no pixel to score"):
        depth_errors(good, np.zeros((10, 10)))


# --- conventions -----------------------------------------------------------------------------


def test_opengl_opencv_axes_round_trip_and_match_opencv_projection() -> None:
    world_from_cam = look_at((0.3, 1.2, 2.0), (-0.1, 0.2, -1.5))
    assert np.allclose(opengl_to_opencv(opengl_to_opencv(world_from_cam)), world_from_cam, atol=1e-15)
    cam_from_world = opencv_cam_from_world(world_from_cam)
    assert np.allclose(cam_from_world @ world_from_cam, np.diag([1.0, -1.0, -1.0, 1.0]), atol=1e-12)
    intr = Intrinsics(fx=110.0, fy=105.0, cx=64.0, cy=47.0, width=128, height=96)
    rng = np.random.default_rng(0)
    # Points in front of the OpenGL camera (z < 0), projected by this project's rule:
    # pixel centre (j + 0.5, i + 0.5), x = cx + fx X / -Z, y = cy - fy Y / -Z.
    p_gl = np.column_stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), -rng.uniform(1, 5, 20)])
    x = intr.cx + intr.fx * p_gl[:, 0] / -p_gl[:, 2]
    y = intr.cy - intr.fy * p_gl[:, 1] / -p_gl[:, 2]
    world = p_gl @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
    rvec, _ = cv2.Rodrigues(cam_from_world[:3, :3])
    uv, _ = cv2.projectPoints(world, rvec, cam_from_world[:3, 3], opencv_camera_matrix(intr), None)
    np.testing.assert_allclose(uv[:, 0, 0], x - 0.5, atol=1e-9)
    np.testing.assert_allclose(uv[:, 0, 1], y - 0.5, atol=1e-9)
    # OpenCV's z is the OpenGL depth (-z).
    np.testing.assert_allclose((world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3])[:, 2], -p_gl[:, 2], atol=1e-12)


# --- stereo ----------------------------------------------------------------------------------


W, H = 192, 144
TARGET = (0.0, -0.35, -3.5)  # where the room's own rig looks


@pytest.fixture(scope="module")
def room() -> Scene:
    return make_scene("room")


def _camera(eye: tuple[float, float, float], target: tuple[float, float, float] = TARGET) -> PinholeCamera:
    return camera_from_fov(W, H, 62.0, look_at(eye, target))


def _intrinsics(cam: PinholeCamera) -> Intrinsics:
    return Intrinsics(fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy, width=cam.width, height=cam.height)


def _views(room: Scene, left: PinholeCamera, right: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    a, b = render_radiance(room, left), render_radiance(room, right)
    gain = np.float32(1.0 / np.percentile(a, 97))
    return linear_to_display_codes(a * gain, 8), linear_to_display_codes(b * gain, 8)


@pytest.mark.parametrize(
    ("right_eye", "right_target", "vertical", "mirrored"),
    [
        ((0.2, 0.0, 0.0), TARGET, False, False),  # partner to the right
        ((-0.2, 0.0, 0.0), TARGET, False, True),  # partner to the left
        ((0.02, 0.2, 0.0), TARGET, True, True),  # partner above
        ((0.25, 0.05, 0.05), (0.3, -0.3, -3.5), False, False),  # toed out, off-plane: a real rectification
    ],
)
def test_sgm_recovers_the_depth_of_a_rendered_room(
    room: Scene, right_eye: tuple[float, ...], right_target: tuple[float, ...], vertical: bool, mirrored: bool
) -> None:
    left_cam, right_cam = _camera((0.0, 0.0, 0.0)), _camera(right_eye, right_target)
    left, right = _views(room, left_cam, right_cam)
    intr = _intrinsics(left_cam)
    pair = rectify_pair(left, right, intr, left_cam.world_from_cam, right_cam.world_from_cam, near=1.4)
    assert (pair.vertical, pair.mirrored, pair.num_disparities) == (vertical, mirrored, 32)
    assert pair.baseline == pytest.approx(np.linalg.norm(np.subtract(right_eye, 0.0)), rel=1e-9)
    z = stereo_depth_sgm(left, right, intr, left_cam.world_from_cam, right_cam.world_from_cam, near=1.4)
    assert z.shape == (H, W) and z.dtype == np.float32
    truth = render_geometry(room, left_cam).z
    rel = (z - truth) / truth
    found = np.isfinite(z)
    # Measured: 85-92 % matched; of those 84-90 % within 10 %, median |error| 1.6-2.3 %,
    # median error within 0.3 % (the misses are depth edges and the plain back wall).
    assert found.mean() > 0.8
    assert np.mean(np.abs(rel[found]) < 0.1) > 0.8
    assert np.median(np.abs(rel[found])) < 0.03
    assert abs(np.median(rel[found])) < 0.01


def test_stereo_rejects_bad_input(room: Scene) -> None:
    left_cam, right_cam = _camera((0.0, 0.0, 0.0)), _camera((0.2, 0.0, 0.0))
    left, right = _views(room, left_cam, right_cam)
    intr = _intrinsics(left_cam)
    a, b = left_cam.world_from_cam, right_cam.world_from_cam
    with pytest.raises(RawnerfError, match="differ in shape"):
        stereo_depth_sgm(left, right[:-1], intr, a, b, near=1.4)
    with pytest.raises(RawnerfError, match="uint8"):
        stereo_depth_sgm(left.astype(np.float32), right.astype(np.float32), intr, a, b, near=1.4)
    with pytest.raises(RawnerfError, match="do not match the intrinsics"):
        stereo_depth_sgm(left, right, dataclasses.replace(intr, width=W + 2), a, b, near=1.4)
    with pytest.raises(RawnerfError, match="too short a baseline"):
        stereo_depth_sgm(left, left, intr, a, a, near=1.4)
    with pytest.raises(RawnerfError, match="closer stereo partner"):
        stereo_depth_sgm(left, right, intr, a, b, near=0.05)
    with pytest.raises(RawnerfError, match="near depth"):
        stereo_depth_sgm(left, right, intr, a, b, near=float("nan"))
    with pytest.raises(RawnerfError, match="4 x 4"):
        stereo_depth_sgm(left, right, intr, a[:3], b, near=1.4)


def test_stereo_partner_is_the_nearest_with_enough_baseline() -> None:
    eyes = [(0.0, 0.0, 0.0), (0.05, 0.0, 0.0), (0.0, 0.15, 0.0), (-0.3, 0.0, 0.0), (0.12, 0.0, 0.0)]
    poses = np.stack([look_at(e, (e[0], e[1], -3.0)) for e in eyes])
    poses[4] = look_at(eyes[4], (5.0, 0.0, -1.0))  # looks 60 degrees away: no overlap
    assert stereo_partner(poses, 0, range(5), min_baseline=0.1) == 2
    assert stereo_partner(poses, 0, range(5), min_baseline=0.1, max_angle_deg=90.0) == 4
    assert stereo_partner(poses, 0, [0, 1, 3], min_baseline=0.01) == 1
    with pytest.raises(RawnerfError, match="at least 0.5 away"):
        stereo_partner(poses, 0, range(5), min_baseline=0.5)


# --- developing and units --------------------------------------------------------------------


def test_developed_8bit_by_hand() -> None:
    raw = np.array([[[0.5, 0.5, 0.5], [1.0, 0.25, 0.0]]], np.float32)
    swap = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]], np.float32)  # a "matrix" that swaps R and B
    # sRGB(0.5) = 1.055 0.5^(1/2.4) - 0.055 = 0.7354 -> 188; sRGB(0.25) -> 137; 1 -> 255.
    np.testing.assert_array_equal(developed_8bit(raw, swap, 1.0), [[[188, 188, 188], [0, 137, 255]]])
    # Twice the exposure and half the gain-free radiance: the same codes.
    np.testing.assert_array_equal(developed_8bit(2 * raw, swap, 1.0, relative_exposure=2.0), developed_8bit(raw, swap, 1.0))
    ramp = np.linspace(0.0, 1.0, 101, dtype=np.float32)[None, :, None].repeat(3, axis=2)
    assert exposure_for(ramp, np.eye(3, dtype=np.float32)) == pytest.approx(1 / 0.97, rel=1e-5)
    assert exposure_for(2 * ramp, np.eye(3, dtype=np.float32), relative_exposure=2.0) == pytest.approx(1 / 0.97, rel=1e-5)


def _ingested_with_true_poses(root: Path, scene: str, views: int) -> Manifest:
    """The manifest of a tiny ``scene`` capture (64x48 mosaics) under ``root``, ingested with its true poses."""
    preset = dataclasses.replace(preset_by_name(scene), views=views, test_views=0, width=64, height=48, jpeg=False)
    make_capture(root / "capture", preset, seed=1)
    write_true_poses(root / "capture")
    ingest(root / "capture", root / "dataset", IngestConfig(workers=1, poses="file"))
    return load_dataset(root / "dataset").manifest


def test_an_ingested_orbit_fills_the_unit_sphere_with_its_objects(tmp_path: Path) -> None:
    manifest = _ingested_with_true_poses(tmp_path, "orbit", 8)
    scene = manifest.scene
    n = scene.normalisation
    assert n is not None
    centres = np.asarray([f.world_from_cam for f in manifest.frames])[:, :3, 3]
    # The tabletop's objects (metres: the cube, the ball, the tower's top, the plinth's corner)
    # lie inside the unit sphere; the cameras, 3.2 m out, outside it.
    objects = np.array([[0.45, 0.5, 0.3], [-0.45, 0.55, 0.35], [-0.15, 1.4, -0.5], [0.9, 0.2, 0.9]])
    moved = n.scale * objects @ n.rotation.T + n.translation
    assert np.linalg.norm(moved, axis=1).max() < 1.0
    distances = np.linalg.norm(centres, axis=1)
    assert distances.min() > 1.5
    # Linear sampling reaches through the sphere from the farthest camera.
    assert scene.parameterisation == "contract" and scene.inner == pytest.approx(distances.max() + 1.0, rel=1e-6)


def test_scene_scale_turns_ingested_bounds_back_into_metres(tmp_path: Path) -> None:
    manifest = _ingested_with_true_poses(tmp_path, "dark-room", 6)
    scale = scene_scale(manifest)
    truth_files = capture_files(tmp_path / "capture")
    for frame in manifest.frames:
        truth, _ = read_exr(truth_files.view(frame.name).depth_z)
        # write_true_poses gives ingest the 0.1 and 99.9 percentiles of the true depth in metres.
        np.testing.assert_allclose(np.asarray(frame.near_far) / scale, np.percentile(truth, [0.1, 99.9]), rtol=1e-6)
    unrecorded = dataclasses.replace(manifest.scene, normalisation=None)
    with pytest.raises(RawnerfError, match="normalisation"):
        scene_scale(dataclasses.replace(manifest, scene=unrecorded))
    flat = dataclasses.replace(manifest.scene, normalisation=Similarity(0.0, np.eye(3), np.zeros(3)))
    with pytest.raises(RawnerfError, match="positive"):
        scene_scale(dataclasses.replace(manifest, scene=flat))
