"""Tests for rawnerf.poses: conventions, formats, normalisation, proxies and one real SfM run.

The SfM test renders its own tiny scene (textured planes at several depths, seen
by a forward-facing rig) with numpy, so it depends on nothing but pycolmap.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from scipy import ndimage

from rawnerf.poses import (
    CameraPoses,
    Intrinsics,
    SfmConfig,
    Similarity,
    bounds_from_points,
    classify_rig,
    compare_poses,
    content_radius,
    fit_similarity,
    focal_from_metadata,
    focus_point,
    invert_rigid,
    llff_to_opengl,
    match_by_stem,
    normalization_for,
    normalize_scene,
    opencv_to_opengl,
    opengl_to_llff,
    opengl_to_opencv,
    proxy_factor,
    proxy_from_linear,
    read_colmap_model,
    read_poses,
    read_poses_bounds,
    read_transforms_json,
    rotation_angle_deg,
    solve_poses,
    white_balance_gains,
    write_poses_bounds,
    write_proxy,
    write_transforms_json,
)
from rawnerf.poses.formats import _cam_from_world_matrix
from rawnerf.poses.sfm import _Model, _pick, _weak_images
from rawnerf.rawio import RawnerfError

# --- helpers --------------------------------------------------------------------------------------


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """(4, 4) OpenGL camera-to-world at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, np.cross(right, forward), -forward, eye
    return pose


def rotation_about(axis, degrees) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.deg2rad(degrees)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def forward_facing_rig(count=12, radius=0.6, target=(0.0, 0.0, -4.0)) -> np.ndarray:
    """(count, 4, 4) cameras on an ellipse in the z = 0 plane, all looking at ``target``."""
    angles = 2 * np.pi * np.arange(count) / count
    return np.stack([look_at([radius * np.cos(a), 0.7 * radius * np.sin(a), 0.0], target) for a in angles])


def orbit_rig(count=16, radius=3.0, arc_deg=360.0) -> np.ndarray:
    angles = np.deg2rad(arc_deg) * np.arange(count) / count
    return np.stack([look_at([radius * np.sin(a), 1.0, radius * np.cos(a)], [0.0, 0.0, 0.0]) for a in angles])


def shared(count: int, k: Intrinsics) -> tuple[Intrinsics, ...]:
    return (k,) * count


def value_noise(rng: np.random.Generator, side: int) -> np.ndarray:
    """(side, side) float32 tiling multi-octave noise in [0.03, 0.97] with sharp-ish blobs."""
    image = np.zeros((side, side), dtype=np.float32)
    grid = np.arange(side, dtype=np.float64)
    for cells, amplitude in ((4, 1.0), (8, 0.7), (16, 0.5), (32, 0.35), (64, 0.25)):
        lattice = rng.random((cells, cells))
        coords = grid * cells / side
        yy, xx = np.meshgrid(coords, coords, indexing="ij")
        image += amplitude * ndimage.map_coordinates(lattice, [yy, xx], order=1, mode="grid-wrap").astype(np.float32)
    image = (image - image.min()) / (image.max() - image.min())
    return np.clip(0.5 + 1.6 * (image - 0.5), 0.03, 0.97).astype(np.float32)


def textured_planes(rng: np.random.Generator) -> list[tuple]:
    """Fronto-parallel quads (z, x0, x1, y0, y1, texture, tile metres) at several depths."""
    return [
        (-6.0, -6.0, 6.0, -5.0, 5.0, value_noise(rng, 256), 3.0),
        (-3.0, -1.5, 0.2, -1.0, 0.8, value_noise(rng, 256), 1.0),
        (-4.0, 0.5, 2.5, -1.5, 0.5, value_noise(rng, 256), 1.5),
        (-2.5, -0.5, 1.0, 0.6, 1.4, value_noise(rng, 256), 0.8),
    ]


def render(world_from_cam: np.ndarray, planes: list[tuple], k: Intrinsics, supersample: int = 2) -> np.ndarray:
    """(H, W) float32 linear radiance of ``planes`` seen by an OpenGL camera (box-filtered)."""
    s = supersample
    u = (np.arange(k.width * s) + 0.5) / s
    v = (np.arange(k.height * s) + 0.5) / s
    uu, vv = np.meshgrid(u, v)
    d_cam = np.stack([(uu - k.cx) / k.fx, -(vv - k.cy) / k.fy, -np.ones_like(uu)], axis=-1)
    d = d_cam @ world_from_cam[:3, :3].T
    o = world_from_cam[:3, 3]
    nearest = np.full(uu.shape, np.inf)
    out = np.zeros(uu.shape, dtype=np.float32)
    for z, x0, x1, y0, y1, texture, tile in planes:
        t = (z - o[2]) / d[..., 2]
        x = o[0] + t * d[..., 0]
        y = o[1] + t * d[..., 1]
        hit = (t > 0) & (t < nearest) & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        side = texture.shape[0]
        coords = [(y[hit] / tile * side) % side, (x[hit] / tile * side) % side]
        out[hit] = ndimage.map_coordinates(texture, coords, order=1, mode="grid-wrap")
        nearest[hit] = t[hit]
    return out.reshape(k.height, s, k.width, s).mean(axis=(1, 3))


def random_poses(rng: np.random.Generator, count: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (count, 1, 1))
    for i in range(count):
        poses[i, :3, :3] = rotation_about(rng.normal(size=3), rng.uniform(-170, 170))
        poses[i, :3, 3] = rng.normal(size=3)
    return poses


# --- conventions ----------------------------------------------------------------------------------


def test_opencv_pose_to_opengl_and_back():
    # An OpenCV camera at (1, 2, 3), turned 90 degrees about world y: it looks along
    # world -x (its +z column). In OpenGL axes the same camera's -z must be world -x.
    world_from_cam_cv = np.eye(4)
    world_from_cam_cv[:3, :3] = rotation_about([0, 1, 0], -90)
    world_from_cam_cv[:3, 3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(world_from_cam_cv[:3, 2], [-1, 0, 0], atol=1e-12)
    gl = opencv_to_opengl(world_from_cam_cv)
    np.testing.assert_allclose(-gl[:3, 2], [-1, 0, 0], atol=1e-12)  # same viewing direction
    np.testing.assert_allclose(gl[:3, 1], -world_from_cam_cv[:3, 1], atol=1e-12)  # y up vs y down
    np.testing.assert_array_equal(gl[:3, 3], [1.0, 2.0, 3.0])
    # A point 2 m in front of the camera: +z in OpenCV, -z in OpenGL camera coordinates.
    point = np.array([-1.0, 2.0, 3.0, 1.0])
    np.testing.assert_allclose(invert_rigid(world_from_cam_cv) @ point, [0, 0, 2, 1], atol=1e-12)
    np.testing.assert_allclose(invert_rigid(gl) @ point, [0, 0, -2, 1], atol=1e-12)
    np.testing.assert_array_equal(opengl_to_opencv(gl), world_from_cam_cv)


def test_invert_rigid_matches_matrix_inverse():
    poses = random_poses(np.random.default_rng(1), 5)
    np.testing.assert_allclose(invert_rigid(poses), np.linalg.inv(poses), atol=1e-12)
    np.testing.assert_allclose(invert_rigid(poses) @ poses, np.tile(np.eye(4), (5, 1, 1)), atol=1e-12)


def test_llff_down_right_back_columns_to_opengl():
    # A hand-made LLFF pose: camera at (0.5, -1, 2) looking along world -z with
    # world +y up. Its columns are down = -y, right = +x, backwards = +z.
    llff = np.array([[0.0, 1.0, 0.0, 0.5], [-1.0, 0.0, 0.0, -1.0], [0.0, 0.0, 1.0, 2.0]])
    gl = llff_to_opengl(llff)
    expected = np.eye(4)
    expected[:3, 3] = [0.5, -1.0, 2.0]
    np.testing.assert_array_equal(gl, expected)
    np.testing.assert_array_equal(opengl_to_llff(gl), llff)
    poses = random_poses(np.random.default_rng(2), 4)
    np.testing.assert_array_equal(llff_to_opengl(opengl_to_llff(poses)), poses)


def test_bounds_from_points_percentiles_of_visible_positive_depths():
    poses = np.stack([look_at([0, 0, 0], [0, 0, -1]), look_at([0, 0, 0], [0, 0, 1])])  # back to back
    depths = np.arange(1.0, 101.0)
    ahead = np.stack([np.zeros(100), np.zeros(100), -depths], axis=1)  # in front of camera 0
    behind = np.array([[0.0, 0.0, 5.0], [0.3, 0.0, 7.0]])  # in front of camera 1 only
    points = np.concatenate([ahead, behind])
    bounds = bounds_from_points(poses, points, percentiles=(10.0, 90.0))
    np.testing.assert_allclose(bounds[0], np.percentile(depths, [10, 90]))
    np.testing.assert_allclose(bounds[1], np.percentile([5.0, np.hypot(0.0, 7.0)], [10, 90]))
    # With visibility lists only the listed points count (LLFF's rule).
    visible = [np.arange(10, 20), np.array([100])]
    bounds = bounds_from_points(poses, points, visible, percentiles=(0.1, 99.9))
    np.testing.assert_allclose(bounds[0], np.percentile(depths[10:20], [0.1, 99.9]))
    np.testing.assert_allclose(bounds[1], [5.0, 5.0])


def test_classify_rig_forward_facing_and_orbits():
    assert classify_rig(forward_facing_rig()) == "forward-facing"
    assert classify_rig(orbit_rig(arc_deg=360)) == "360"
    assert classify_rig(orbit_rig(arc_deg=180)) == "360"
    assert classify_rig(orbit_rig(count=8, arc_deg=40)) == "forward-facing"
    # Tilting a forward-facing rig as a whole changes nothing.
    tilt = np.eye(4)
    tilt[:3, :3] = rotation_about([1, 1, 0], 70)
    assert classify_rig(tilt @ forward_facing_rig()) == "forward-facing"


def test_focus_point_of_an_orbit_is_its_centre():
    poses = orbit_rig()
    poses[:, :3, 3] += [1.0, -2.0, 0.5]
    np.testing.assert_allclose(focus_point(poses), [1.0, -2.0, 0.5], atol=1e-9)
    assert focus_point(np.tile(np.eye(4), (3, 1, 1))) is None  # parallel axes never meet


def make_scene(poses_gl: np.ndarray, rng: np.random.Generator) -> CameraPoses:
    points = rng.normal(size=(200, 3)) * [1.5, 1.0, 0.5] + [0.0, 0.0, -4.0]
    k = Intrinsics(180.0, 180.0, 100.0, 75.0, 200, 150)
    poses = CameraPoses(tuple(f"v{i}" for i in range(len(poses_gl))), poses_gl, shared(len(poses_gl), k), points)
    return dataclasses.replace(poses, bounds=bounds_from_points(poses_gl, points))


def test_normalize_forward_facing_puts_near_bound_at_4_3_and_undoes():
    rng = np.random.default_rng(3)
    moved = Similarity(2.5, rotation_about([0.2, 1, 0.1], 40), [3.0, -1.0, 7.0])
    scene = make_scene(forward_facing_rig(), rng).transformed(moved)
    assert classify_rig(scene.world_from_cam) == "forward-facing"
    step = normalization_for(scene, "forward-facing")
    normal = normalize_scene(scene, "forward-facing")
    np.testing.assert_allclose(normal.bounds.min(), 1.0 / 0.75, rtol=1e-12)
    np.testing.assert_allclose(normal.camera_centres.mean(axis=0), 0.0, atol=1e-12)
    # The average camera now looks down -z with +y up.
    mean_direction = normal.viewing_directions.mean(axis=0)
    np.testing.assert_allclose(mean_direction / np.linalg.norm(mean_direction), [0, 0, -1], atol=1e-12)
    # Every rotation stays a rotation; depths scale with the scene.
    rotations = normal.world_from_cam[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(rotations, 1, 2) @ rotations, np.tile(np.eye(3), (12, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(normal.bounds, scene.bounds * step.scale, rtol=1e-12)
    back = normal.transformed(step.inverse())
    np.testing.assert_allclose(back.world_from_cam, scene.world_from_cam, atol=1e-12)
    np.testing.assert_allclose(back.points, scene.points, atol=1e-12)
    # The record keeps the whole history: undoing it returns to the first frame.
    x = np.array([0.0, 0.0, -4.0])
    np.testing.assert_allclose(
        normal.world_from_source.apply_to_points(x), step.apply_to_points(moved.apply_to_points(x)), atol=1e-12
    )
    original = normal.transformed(normal.world_from_source.inverse())
    np.testing.assert_allclose(original.world_from_cam, forward_facing_rig(), atol=1e-12)


def test_normalize_360_centres_the_orbit_in_the_unit_sphere_with_y_up():
    rng = np.random.default_rng(4)
    # No bounds: nothing says where the content is, so the cameras go inside the unit sphere.
    scene = dataclasses.replace(make_scene(orbit_rig(), rng), bounds=None)
    tilted = Similarity(0.3, rotation_about([1, 0, 0.3], 35), [5.0, 5.0, -2.0])
    normal = normalize_scene(scene.transformed(tilted), "360")
    distances = np.linalg.norm(normal.camera_centres, axis=1)
    np.testing.assert_allclose(distances.max(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(focus_point(normal.world_from_cam), 0.0, atol=1e-9)
    up = normal.world_from_cam[:, :3, 1].mean(axis=0)
    np.testing.assert_allclose(up / np.linalg.norm(up), [0, 1, 0], atol=1e-12)
    # Normalising the tilted and the original scene gives the same result.
    np.testing.assert_allclose(normal.world_from_cam, normalize_scene(scene, "360").world_from_cam, atol=1e-9)


def test_normalize_360_fills_the_unit_sphere_with_the_content_not_the_cameras():
    # An object of radius 0.8 at the centre of an orbit of radius sqrt(10) ~ 3.16.
    rng = np.random.default_rng(5)
    direction = rng.normal(size=(2000, 3))
    points = 0.8 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    poses_gl = orbit_rig()
    k = Intrinsics(180.0, 180.0, 100.0, 75.0, 200, 150)
    scene = CameraPoses(tuple(f"v{i}" for i in range(len(poses_gl))), poses_gl, shared(len(poses_gl), k), points)
    scene = dataclasses.replace(scene, bounds=bounds_from_points(poses_gl, points))
    # Each near bound is ~ distance - 0.8, so the content radius is ~ 1.1 x 0.8.
    radius = content_radius(scene, np.zeros(3))
    assert 0.8 * 1.1 * 0.97 < radius < 0.8 * 1.1 * 1.01
    normal = normalize_scene(scene, "360")
    moved = normal.world_from_source.apply_to_points(points)
    assert np.linalg.norm(moved, axis=1).max() < 1.0  # the whole object inside the unit sphere
    assert np.linalg.norm(moved, axis=1).max() > 0.85  # and filling it
    np.testing.assert_allclose(np.linalg.norm(normal.camera_centres, axis=1), np.sqrt(10.0) / radius, rtol=1e-9)


def test_content_radius_stays_between_a_quarter_and_all_of_the_camera_distance():
    poses_gl = orbit_rig(radius=4.0)
    distance = float(np.linalg.norm(poses_gl[0, :3, 3]))
    k = Intrinsics(180.0, 180.0, 100.0, 75.0, 200, 150)
    scene = CameraPoses(tuple(f"v{i}" for i in range(len(poses_gl))), poses_gl, shared(len(poses_gl), k), None)
    n = len(poses_gl)
    # Content right at the cameras (a room shot from inside): every camera inside the unit sphere.
    close = dataclasses.replace(scene, bounds=np.tile([0.01, 5.0], (n, 1)))
    assert content_radius(close, np.zeros(3)) == pytest.approx(distance)
    # A near bound at the centre (a stray point): not a speck, a quarter of the distance.
    far = dataclasses.replace(scene, bounds=np.tile([distance, 9.0], (n, 1)))
    assert content_radius(far, np.zeros(3)) == pytest.approx(0.25 * distance)
    assert content_radius(scene, np.zeros(3)) == pytest.approx(distance)  # no bounds


def test_similarity_algebra():
    a = Similarity(2.0, rotation_about([0, 0, 1], 30), [1.0, 2.0, 3.0])
    b = Similarity(0.5, rotation_about([1, 0, 0], -50), [0.0, -1.0, 4.0])
    x = np.random.default_rng(5).normal(size=(7, 3))
    np.testing.assert_allclose(b.after(a).apply_to_points(x), b.apply_to_points(a.apply_to_points(x)), atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply_to_points(a.apply_to_points(x)), x, atol=1e-12)
    np.testing.assert_allclose(a.matrix() @ np.append(x[0], 1.0), np.append(a.apply_to_points(x[0]), 1.0), atol=1e-12)


def test_fit_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(6)
    source = rng.normal(size=(30, 3))
    truth = Similarity(3.7, rotation_about([0.3, -1, 0.5], 123), [10.0, -4.0, 2.5])
    fitted = fit_similarity(source, truth.apply_to_points(source))
    np.testing.assert_allclose(fitted.scale, 3.7, rtol=1e-12)
    np.testing.assert_allclose(fitted.rotation, truth.rotation, atol=1e-12)
    np.testing.assert_allclose(fitted.translation, truth.translation, atol=1e-11)
    # With noise, the fit is the least-squares one: residuals shrink, not vanish.
    noisy = truth.apply_to_points(source) + rng.normal(scale=0.01, size=source.shape)
    fitted = fit_similarity(source, noisy)
    assert abs(fitted.scale - 3.7) < 0.01
    assert rotation_angle_deg(fitted.rotation, truth.rotation) < 0.2


def test_rotation_angle_is_precise_for_small_and_large_angles():
    for degrees in (1e-4, 0.3, 45.0, 179.0):
        r = rotation_about([1, 2, 3], degrees)
        np.testing.assert_allclose(rotation_angle_deg(np.eye(3), r), degrees, rtol=1e-7)


def test_compare_poses_after_alignment():
    truth = CameraPoses(tuple("abcdef"), orbit_rig(count=6), shared(6, Intrinsics(100, 100, 50, 50, 100, 100)))
    moved = truth.transformed(Similarity(0.2, rotation_about([0, 1, 1], 77), [1.0, 2.0, 3.0]))
    errors = compare_poses(moved, truth)
    assert errors.rotation_deg.max() < 1e-9 and errors.centre_error.max() < 1e-12
    # One camera turned by 2 degrees: the robust alignment puts the whole error on
    # it and leaves the others exact (a plain least-squares mean would share it out).
    poses = moved.world_from_cam.copy()
    poses[2, :3, :3] = rotation_about([1, 0, 0], 2.0) @ poses[2, :3, :3]
    errors = compare_poses(CameraPoses(moved.names, poses, moved.intrinsics), truth)
    np.testing.assert_allclose(errors.rotation_deg[2], 2.0, rtol=1e-6)
    assert errors.rotation_deg[[0, 1, 3, 4, 5]].max() < 1e-6
    assert errors.centre_error.max() < 1e-8  # centres untouched
    np.testing.assert_allclose(errors.rig_size, 6.0, rtol=1e-12)  # orbit diameter
    assert compare_poses(moved.subset(list("abcd")), truth).missing == ("e", "f")


def test_intrinsics_rescale_to_binned_grid():
    k = Intrinsics(1000.0, 1010.0, 2592.0, 1732.0, 5184, 3464, k1=-0.05)
    half = k.rescaled(2592, 1732)
    assert (half.fx, half.fy, half.cx, half.cy, half.k1) == (500.0, 505.0, 1296.0, 866.0, -0.05)
    # A proxy of 3x3 blocks with a remainder cropped: the exact factor, not the size ratio.
    proxy = Intrinsics(100.0, 100.0, 50.0, 40.0, 100, 80)
    binned = proxy.scaled(3, 3, 301, 242)
    assert (binned.fx, binned.cx, binned.cy, binned.width, binned.height) == (300.0, 150.0, 120.0, 301, 242)


# --- formats --------------------------------------------------------------------------------------


def test_transforms_json_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(7)
    scene = make_scene(forward_facing_rig(5), rng)
    moved = Similarity(1.3, rotation_about([1, 1, 1], 20), [0.1, 0.2, 0.3])
    scene = normalize_scene(scene.transformed(moved), "forward-facing")
    path = tmp_path / "transforms.json"
    write_transforms_json(path, scene, [f"images/{n}.png" for n in scene.names])
    data = json.loads(path.read_text())
    assert data["camera_model"] == "PINHOLE" and data["fl_x"] == 180.0 and data["w"] == 200
    assert data["frames"][0]["file_path"] == "images/v0.png"
    back = read_transforms_json(path)
    assert back.names == tuple(f"images/{n}.png" for n in scene.names)
    np.testing.assert_array_equal(back.world_from_cam, scene.world_from_cam)
    np.testing.assert_array_equal(back.bounds, scene.bounds)
    assert back.intrinsics == scene.intrinsics
    np.testing.assert_array_equal(back.world_from_source.matrix(), scene.world_from_source.matrix())
    # Per-image cameras with distortion go into each frame, as OPENCV.
    cams = tuple(Intrinsics(100.0 + i, 101.0, 50.5, 40.25, 100, 80, k1=0.01 * i, p2=-1e-4) for i in range(5))
    varied = CameraPoses(scene.names, scene.world_from_cam, cams)
    write_transforms_json(path, varied)
    data = json.loads(path.read_text())
    assert data["camera_model"] == "OPENCV" and "fl_x" not in data and data["frames"][3]["fl_x"] == 103.0
    back = read_transforms_json(path)
    assert back.intrinsics == cams and back.bounds is None
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, no leftovers


def test_transforms_json_blender_style_and_errors(tmp_path):
    path = tmp_path / "transforms.json"
    frame = {"file_path": "./r_0", "transform_matrix": np.eye(4).tolist()}
    path.write_text(json.dumps({"camera_angle_x": 2 * math.atan(0.5), "w": 800, "h": 600, "frames": [frame]}))
    k = read_transforms_json(path).intrinsics[0]
    assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((800.0, 800.0, 400.0, 300.0))
    path.write_text(json.dumps({"camera_angle_x": 0.7, "frames": [frame]}))
    with pytest.raises(RawnerfError, match="transforms.json: transforms.json gives no image size"):
        read_transforms_json(path)
    path.write_text("{not json")
    with pytest.raises(RawnerfError, match=r"transforms\.json: cannot read"):
        read_transforms_json(path)


def test_poses_bounds_read_matches_hand_computation_and_round_trips(tmp_path):
    # Two hand-made rows: camera 0 at the origin looking down world -z (LLFF columns
    # down = -y, right = +x, back = +z); camera 1 at (1, 0, 0) turned 90 degrees
    # about y, looking down world -x (down = -y, right = -z, back = +x).
    rows = np.array(
        [
            [0, 1, 0, 0.0, 480, -1, 0, 0, 0.0, 640, 0, 0, 1, 0.0, 500, 1.5, 20.0],
            [0, 0, 1, 1.0, 480, -1, 0, 0, 0.0, 640, 0, -1, 0, 0.0, 500, 2.0, 30.0],
        ],
        dtype=np.float64,
    )
    path = tmp_path / "poses_bounds.npy"
    np.save(path, rows)
    poses = read_poses_bounds(path, ["a.dng", "b.dng"])
    np.testing.assert_array_equal(poses.world_from_cam[0], np.eye(4))
    np.testing.assert_allclose(poses.viewing_directions[1], [-1, 0, 0])
    np.testing.assert_allclose(poses.world_from_cam[1, :3, 1], [0, 1, 0])  # up
    np.testing.assert_array_equal(poses.camera_centres[1], [1.0, 0.0, 0.0])
    assert poses.intrinsics[0] == Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    np.testing.assert_array_equal(poses.bounds, [[1.5, 20.0], [2.0, 30.0]])
    out = tmp_path / "out.npy"
    write_poses_bounds(out, poses)
    np.testing.assert_array_equal(np.load(out, allow_pickle=False), rows)
    with pytest.raises(RawnerfError, match=r"poses_bounds\.npy: 2 poses for 3 images"):
        read_poses_bounds(path, ["a", "b", "c"])


def build_reconstruction(world_from_cam_gl: np.ndarray, points: np.ndarray, k: Intrinsics) -> pycolmap.Reconstruction:
    """A pycolmap model with one PINHOLE camera, these poses and every point seen by every image."""
    rec = pycolmap.Reconstruction()
    camera = pycolmap.Camera.create_from_model_name(1, "PINHOLE", k.fx, k.width, k.height)
    camera.params = [k.fx, k.fy, k.cx, k.cy]
    rec.add_camera_with_trivial_rig(camera)
    for i, pose in enumerate(world_from_cam_gl):
        cam_from_world = invert_rigid(opengl_to_opencv(pose))
        in_cam = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        pixels = in_cam[:, :2] / in_cam[:, 2:] * [k.fx, k.fy] + [k.cx, k.cy]
        image = pycolmap.Image(name=f"IMG_{i:04d}.JPG", keypoints=pixels, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(cam_from_world[:3, :4]))
    for j, xyz in enumerate(points):
        track = pycolmap.Track()
        for i in range(len(world_from_cam_gl)):
            track.add_element(i + 1, j)
        rec.add_point3D(xyz, track)
    return rec


def test_colmap_model_import_and_importers_agree(tmp_path):
    rng = np.random.default_rng(8)
    k = Intrinsics(150.0, 152.0, 99.5, 74.5, 200, 150)
    poses_gl = forward_facing_rig(3, radius=0.5)
    points = rng.normal(size=(40, 3)) * 0.5 + [0.0, 0.0, -4.0]
    rec = build_reconstruction(poses_gl, points, k)
    assert rec.compute_mean_reprojection_error() < 1e-9
    model_dir = tmp_path / "scene" / "sparse" / "0"
    model_dir.mkdir(parents=True)
    rec.write(model_dir)
    poses = read_colmap_model(tmp_path / "scene")
    assert poses.names == ("IMG_0000.JPG", "IMG_0001.JPG", "IMG_0002.JPG")
    np.testing.assert_allclose(poses.world_from_cam, poses_gl, atol=1e-12)
    assert poses.shared_intrinsics == k
    np.testing.assert_allclose(poses.points, points, atol=1e-12)
    depths = (points[None] - poses_gl[:, None, :3, 3]) @ -poses_gl[:, :3, 2].T
    expected = np.stack([np.percentile(np.diagonal(depths, axis1=0, axis2=2)[:, i], [0.1, 99.9]) for i in range(3)])
    np.testing.assert_allclose(poses.bounds, expected, rtol=1e-12)
    # The same cameras through transforms.json and poses_bounds.npy read back equal.
    write_transforms_json(tmp_path / "transforms.json", poses)
    via_json = read_transforms_json(tmp_path / "transforms.json")
    square_pixels = shared(3, Intrinsics(150.0, 150.0, 100.0, 75.0, 200, 150))
    square = CameraPoses(poses.names, poses.world_from_cam, square_pixels, bounds=poses.bounds)
    write_poses_bounds(tmp_path / "poses_bounds.npy", square)
    via_llff = read_poses_bounds(tmp_path / "poses_bounds.npy", list(poses.names))
    for other in (via_json, via_llff):
        np.testing.assert_allclose(other.world_from_cam, poses.world_from_cam, atol=1e-15)
        np.testing.assert_allclose(other.bounds, poses.bounds, rtol=1e-15)
    assert via_llff.shared_intrinsics == square.shared_intrinsics


def test_rawnerf_reference_layout_ingests_as_it_is(tmp_path):
    rng = np.random.default_rng(9)
    k = Intrinsics(150.0, 150.0, 100.0, 75.0, 200, 150)
    poses_gl = forward_facing_rig(3)
    rec = build_reconstruction(poses_gl, rng.normal(size=(30, 3)) + [0, 0, -4.0], k)
    scene = tmp_path / "scene"
    (scene / "sparse" / "0").mkdir(parents=True)
    (scene / "raw").mkdir()
    rec.write(scene / "sparse" / "0")
    raw_names = [f"raw/IMG_{i:04d}.dng" for i in (2, 0, 1, 7)]
    for name in raw_names:
        (scene / name).write_bytes(b"")
    np.save(scene / "poses_bounds.npy", np.zeros((3, 17)))  # ignored: sparse/0 comes first
    poses = read_poses(scene)
    np.testing.assert_allclose(poses.world_from_cam, poses_gl, atol=1e-12)
    matched, missing = match_by_stem(poses, raw_names)
    assert matched.names == tuple(raw_names[:3]) and missing == ("raw/IMG_0007.dng",)
    np.testing.assert_allclose(matched.world_from_cam, poses_gl[[2, 0, 1]], atol=1e-12)
    with pytest.raises(RawnerfError, match="pass the image names"):
        read_poses(scene / "poses_bounds.npy")
    with pytest.raises(RawnerfError, match="no poses here"):
        read_poses(scene / "raw")


def test_cam_from_world_property_and_method_both_work():
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([0.1, 0.2, 0.3])), np.array([1.0, 2.0, 3.0]))

    class Before312:
        cam_from_world = pose

    class Since312:
        def cam_from_world(self):
            return pose

    np.testing.assert_array_equal(_cam_from_world_matrix(Before312()), _cam_from_world_matrix(Since312()))
    np.testing.assert_allclose(_cam_from_world_matrix(Since312())[:3, 3], [1.0, 2.0, 3.0])


# --- proxies --------------------------------------------------------------------------------------


def test_proxy_of_a_6_stop_dark_noisy_frame_matches_the_normal_one():
    rng = np.random.default_rng(10)
    k = Intrinsics(180.0, 180.0, 100.0, 75.0, 200, 150)
    radiance = render(look_at([0, 0, 0], [0, 0, -4]), textured_planes(rng), k)
    colour = np.array([0.45, 1.0, 0.7], dtype=np.float32)  # camera RGB of the scene's gray
    normal = (0.8 * radiance[..., None] * colour).astype(np.float32)
    dark = normal / np.float32(64.0) + rng.normal(scale=0.002, size=normal.shape).astype(np.float32)
    gains = white_balance_gains(colour)
    np.testing.assert_allclose(gains, [1 / 0.45, 1.0, 1 / 0.7], rtol=1e-6)
    bright_proxy = proxy_from_linear(normal, gains)
    dark_proxy = proxy_from_linear(dark, gains)
    naive = np.round(np.clip(dark * gains, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)
    assert bright_proxy.shape == dark_proxy.shape == (150, 200, 3) and dark_proxy.dtype == np.uint8
    # Exposure is normalised: the dark proxy is as bright as the normal one, not 6 stops down.
    assert abs(float(np.median(dark_proxy)) - float(np.median(bright_proxy))) < 12
    assert float(np.median(naive)) < 0.5 * float(np.median(bright_proxy))
    # And its structure survives the noise: gray levels correlate strongly.
    corr = np.corrcoef(dark_proxy.mean(axis=2).ravel(), bright_proxy.mean(axis=2).ravel())[0, 1]
    assert corr > 0.8
    # White balance made the gray scene gray.
    means = bright_proxy.reshape(-1, 3).mean(axis=0)
    assert means.max() - means.min() < 3.0


def test_proxy_downscales_by_whole_blocks_and_writes_png(tmp_path):
    import OpenImageIO as oiio

    assert proxy_factor(3464 // 2, 5184 // 2, 1600) == 2
    assert proxy_factor(150, 200, 1600) == 1
    rgb = np.random.default_rng(11).random((301, 242, 3)).astype(np.float32)
    proxy = proxy_from_linear(rgb, max_size=101)
    assert proxy.shape == (100, 80, 3)  # 3x3 blocks, remainder dropped
    path = tmp_path / "p.png"
    write_proxy(path, proxy)
    back = oiio.ImageBuf(str(path)).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(back, proxy)


# --- SfM ------------------------------------------------------------------------------------------


#: The rendered captures' camera: 200 x 150 pixels, focal length 180 px.
RENDER_K = Intrinsics(180.0, 180.0, 100.0, 75.0, 200, 150)


def _rendered_views(folder: Path) -> tuple[list[tuple[str, Path]], np.ndarray]:
    """12 proxies of textured planes seen by a forward-facing rig, written into ``folder``: (name, path) and the rig's poses."""
    planes = textured_planes(np.random.default_rng(12))
    rig = forward_facing_rig(12)
    folder.mkdir(parents=True, exist_ok=True)
    images = []
    for i, pose in enumerate(rig):
        path = folder / f"v{i:02d}.png"
        write_proxy(path, proxy_from_linear(np.repeat(render(pose, planes, RENDER_K)[..., None], 3, axis=2)))
        images.append((f"view{i:02d}", path))
    return images, rig


def test_sfm_poses_a_rendered_capture_and_reports_blank_frames(tmp_path):
    k = RENDER_K
    images, rig = _rendered_views(tmp_path / "sfm" / "images")  # inputs inside the work folder, as ingest does
    for name in ("black", "flat"):  # frames with nothing to detect
        path = tmp_path / f"{name}.png"
        write_proxy(path, np.full((150, 200, 3), 0 if name == "black" else 128, dtype=np.uint8))
        images.insert(5, (name, path))
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))  # a truncated file
    images.append(("broken", broken))
    # One thread makes COLMAP deterministic (the house rule for tests). Renders this
    # small reproject to ~0.16 px; a mapping stuck in a wrong minimum (seen about
    # once in 20 multi-threaded runs: one camera 3 degrees off) shows ~0.27 px, so
    # the suspicion threshold is lowered to send that case to global mapping.
    config = SfmConfig(seed=1, num_threads=1, max_reprojection_px=0.25)
    result = solve_poses(images, tmp_path / "sfm", config)
    assert result.registered == tuple(f"view{i:02d}" for i in range(12))
    assert set(result.dropped) == {"black", "flat", "broken"}
    assert result.dropped["black"].startswith("no features") and "could not read" in result.dropped["broken"]
    assert broken.read_bytes()[:4] == b"\x89PNG"  # inputs untouched
    assert "posed 12 of 15" in result.report() and "dropped black" in result.report()
    assert min(result.points_per_image.values()) > 50
    assert result.mean_reprojection_px < 0.5
    truth = CameraPoses(result.registered, rig, shared(12, k))
    errors = compare_poses(result.poses, truth)
    # Seen over 30 multi-threaded runs: at most 0.44 degrees and 1.5 % of the rig.
    assert errors.rotation_deg.max() < 1.0
    assert errors.centre_error.max() < 0.03
    assert abs(result.poses.intrinsics[0].fx - 180.0) < 0.08 * 180.0  # seen: 171.6 to 181.4
    assert classify_rig(result.poses.world_from_cam) == "forward-facing"
    assert result.poses.bounds.shape == (12, 2) and np.all(result.poses.bounds[:, 0] > 0)
    # The chosen model on disk reads back as the same poses (prefixed COLMAP names).
    on_disk = read_colmap_model(result.model_dir)
    assert on_disk.names[0] == "00000_view00.png"
    np.testing.assert_allclose(on_disk.world_from_cam, result.poses.world_from_cam, atol=1e-12)
    assert result.log_path is not None and result.log_path.stat().st_size > 0
    # With a minimum above what registers, the run stops and says what happened.
    with pytest.raises(RawnerfError, match=r"posed 12 of 15 images, fewer than the 13 required.*registered: view00"):
        solve_poses(images, tmp_path / "sfm", dataclasses.replace(config, min_registered=13))
    assert all(Path(p).is_file() for _, p in images)  # a second run in the same folder keeps the inputs
    staged = tmp_path / "sfm" / "colmap" / "images" / "00000_view00.png"
    with pytest.raises(RawnerfError, match="lies inside the SfM work folder"):
        solve_poses([("a", staged)] + images[1:], tmp_path / "sfm", SfmConfig())


def test_weakly_posed_images_are_those_seeing_few_points():
    weak, note = _weak_images({"a": 400, "b": 380, "c": 99, "d": 420, "e": 101, "f": 410})
    assert weak == ("c",)  # a quarter of the median (400) is 100
    assert note == ["weakly posed (fewer than 25% of the median 400 points): c (99)"]
    assert _weak_images({"a": 10, "b": 12}) == ((), [])


def test_focal_from_metadata_by_hand():
    """A 30 mm lens on 14.2222 px/mm is 426.67 px on a 512 x 384 mosaic; a 29 mm 35 mm-equivalent
    is 29 / 43.2666 of the 640 px diagonal; zooms, mixed sources and gaps give no focal length."""
    exact = {"focal_length_mm": 30.0, "focal_plane_px_per_mm": 14.2222}
    known = focal_from_metadata([exact, exact], 512, 384)
    assert known is not None and known.source.startswith("FocalLength x FocalPlaneXResolution")
    assert known.factor * 512 == pytest.approx(426.666, rel=1e-4)
    assert known.describe(256, 192) == "focal length held at 213.3 px (FocalLength x FocalPlaneXResolution)"
    f35 = {"focal_length_mm": 30.0, "focal_length_35mm": 29.0}
    known = focal_from_metadata([f35], 512, 384)
    assert known is not None and known.factor * 512 == pytest.approx(29.0 / 43.2666 * 640.0, rel=1e-6)
    assert focal_from_metadata([exact, {**exact, "focal_length_mm": 35.0}], 512, 384) is None  # a zoom moved
    assert focal_from_metadata([exact, f35], 512, 384) is None
    assert focal_from_metadata([exact, {"focal_length_mm": 30.0}], 512, 384) is None
    assert focal_from_metadata([], 512, 384) is None
    assert focal_from_metadata([{"focal_length_mm": 30.0, "focal_plane_px_per_mm": 1e4}], 512, 384) is None  # not believed


def test_sfm_holds_a_known_focal_length(tmp_path):
    """Given the focal length, SfM keeps it exactly (a forward-facing rig constrains it weakly)."""
    k = RENDER_K
    images, rig = _rendered_views(tmp_path / "views")
    config = SfmConfig(seed=1, num_threads=1, max_reprojection_px=0.25, known_focal_factor=180.0 / 200.0)
    result = solve_poses(images, tmp_path / "sfm", config)
    assert len(result.registered) == 12
    assert result.poses.intrinsics[0].fx == pytest.approx(180.0, abs=1e-6)
    errors = compare_poses(result.poses, CameraPoses(result.registered, rig, shared(12, k)))
    assert errors.rotation_deg.max() < 0.5


def test_sfm_total_failure_is_an_error_not_an_empty_result(tmp_path):
    images = []
    for i in range(4):
        path = tmp_path / f"blank{i}.png"
        write_proxy(path, np.full((60, 80, 3), 10 * i, dtype=np.uint8))
        images.append((f"blank{i}", path))
    keep = tmp_path / "work" / "notes.txt"  # not ours: must survive the run
    keep.parent.mkdir()
    keep.write_text("mine")
    expected = r"work/colmap: SfM posed 0 of 4 images.*4 images gave \(almost\) no features"
    with pytest.raises(RawnerfError, match=expected):
        solve_poses(images, tmp_path / "work", SfmConfig())
    assert keep.read_text() == "mine"


def test_model_choice_prefers_trusted_models_of_about_the_same_size():
    suspect = _Model("incremental", None, 100, 0.6)
    assert _pick([suspect, _Model("global", None, 95, 0.3)], 0.5).mapper == "global"
    assert _pick([suspect, _Model("global", None, 50, 0.3)], 0.5).mapper == "incremental"
    assert _pick([_Model("incremental", None, 30, 0.2), _Model("global", None, 31, 0.25)], 0.5).size == 31


def test_sequential_matching_needs_no_vocabulary_tree(tmp_path):
    # Views around an ellipse in capture order: each overlaps its neighbours, which is what
    # sequential matching pairs (loop detection, which needs a download, is off).
    rng = np.random.default_rng(13)
    k = Intrinsics(160.0, 160.0, 80.0, 60.0, 160, 120)
    planes = textured_planes(rng)
    rig = forward_facing_rig(10, radius=0.8)
    images = []
    for i, pose in enumerate(rig):
        path = tmp_path / f"s{i:02d}.png"
        write_proxy(path, proxy_from_linear(np.repeat(render(pose, planes, k)[..., None], 3, axis=2)))
        images.append((f"s{i:02d}", path))
    config = SfmConfig(matcher="sequential", sequential_overlap=3, num_threads=1, max_reprojection_px=0.25)
    result = solve_poses(images, tmp_path / "work", config)
    assert result.notes[0] == "sequential matching of 10 images"
    assert len(result.registered) == 10
    assert compare_poses(result.poses, CameraPoses(result.registered, rig, shared(10, k))).rotation_deg.max() < 1.0
