"""rawnerf-view's pure parts: camera path files, viser <-> OpenGL cameras, the develop of a
cached frame, and the render worker's cancellation (no run, no server, no browser)."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rawnerf.isp.colour_dng import ColourTransform
from rawnerf.isp.develop import DevelopPlan
from rawnerf.nerf.outputs.viewer import Look, RenderWorker, Request, SceneLook, develop_frame, next_free_name, pixel_at
from rawnerf.nerf.outputs.viewer_camera import (
    look_of,
    matrix_from_wxyz,
    vertical_fov,
    viewer_intrinsics,
    viser_from_world,
    world_from_viser,
)
from rawnerf.nerf.outputs.views import interpolate_keyframes, read_camera_path, write_camera_path
from rawnerf.rawio import RawnerfError


def _pose(angle_deg: float, axis: tuple[float, float, float], centre: tuple[float, float, float]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * np.asarray(axis, float) / np.linalg.norm(axis)).as_matrix()
    m[:3, 3] = centre
    return m


# -- camera path files ---------------------------------------------------------------------------


def test_camera_path_round_trip_and_interpolation(tmp_path: Path) -> None:
    keys = np.stack([_pose(0, (0, 1, 0), (0, 0, 0)), _pose(30, (0, 1, 0), (1, 0, 0)), _pose(60, (1, 1, 0), (1, 2, -1))])
    path = tmp_path / "path.json"
    write_camera_path(path, keys, frames=9, fov_deg=40.0)
    record = json.loads(path.read_text())
    assert record["version"] == 1 and record["convention"] == "opengl world_from_cam" and len(record["poses"]) == 3
    back = read_camera_path(path)
    np.testing.assert_array_equal(back.keyframes, keys)
    assert back.frames == 9 and back.fov_deg == 40.0
    frames = interpolate_keyframes(back.keyframes, 9)
    assert frames.shape == (9, 4, 4)
    # Keyframes land on frames 0, 4 and 8; between them rotations are rigid and halfway.
    np.testing.assert_array_equal(frames[[0, 4, 8]], keys)
    np.testing.assert_allclose(frames[:, :3, :3] @ np.transpose(frames[:, :3, :3], (0, 2, 1)), np.broadcast_to(np.eye(3), (9, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(frames[2, :3, 3], [0.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(frames[2, :3, :3], _pose(15, (0, 1, 0), (0, 0, 0))[:3, :3], atol=1e-12)
    # K frames of K keyframes are the keyframes; one keyframe repeats.
    np.testing.assert_array_equal(interpolate_keyframes(keys, 3), keys)
    assert interpolate_keyframes(keys[:1], 4).shape == (4, 4, 4)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not JSON"),
        ("[1, 2]", "not a JSON object"),
        ('{"version": 2, "convention": "opengl world_from_cam", "poses": []}', "version 2"),
        ('{"version": 1, "convention": "opencv cam_from_world", "poses": []}', "convention"),
        ('{"version": 1, "convention": "opengl world_from_cam"}', "no 'poses'"),
        ('{"version": 1, "convention": "opengl world_from_cam", "poses": []}', "non-empty list of 4x4"),
        ('{"version": 1, "convention": "opengl world_from_cam", "poses": [[1, 2], [3]]}', "not a list of 4x4"),
        ('{"version": 1, "convention": "opengl world_from_cam", "poses": [[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]]}', "pose 0 is not a rigid"),
        ('{"version": 1, "convention": "opengl world_from_cam", "poses": [[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]]}', "pose 0 is not a rigid"),
        ('{"version": 1, "convention": "opengl world_from_cam", "poses": [[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]], "frames": 1}', "'frames'"),
        ('{"version": 1, "convention": "opengl world_from_cam", "poses": [[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]], "fov_deg": 190}', "'fov_deg'"),
    ],
)
def test_bad_camera_path_is_one_line_error(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(RawnerfError, match=message) as info:
        read_camera_path(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_camera_path_is_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(RawnerfError, match="unreadable camera path"):
        read_camera_path(tmp_path / "absent.json")


# -- viser <-> OpenGL cameras ----------------------------------------------------------------------


def test_viser_camera_conversion() -> None:
    """viser's camera is OpenCV (looks down +z, y down); ours OpenGL (looks down -z, y up)."""
    # viser's identity orientation looks down world +z with image "up" along world -y:
    # in OpenGL axes that camera's -z (view) is world +z and its +y is world -y.
    gl = world_from_viser(np.array([1.0, 0, 0, 0]), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(-gl[:3, 2], [0, 0, 1])
    np.testing.assert_allclose(gl[:3, 1], [0, -1, 0])
    np.testing.assert_allclose(gl[:3, 3], [1, 2, 3])
    for pose in (_pose(37, (1, 2, 3), (0.1, -0.2, 0.3)), _pose(179, (0, 1, 0), (0, 0, 5)), _pose(-90, (1, 0, 0), (0, 0, 0))):
        wxyz, position = viser_from_world(pose)
        assert wxyz[0] >= 0 and abs(np.linalg.norm(wxyz) - 1) < 1e-12
        np.testing.assert_allclose(world_from_viser(wxyz, position), pose, atol=1e-12)
        # viser's camera +z (its look direction) is our -z; its -y (up) our +y.
        r_cv = matrix_from_wxyz(wxyz)
        np.testing.assert_allclose(r_cv[:, 2], -pose[:3, 2], atol=1e-12)
        np.testing.assert_allclose(-r_cv[:, 1], pose[:3, 1], atol=1e-12)
        position, look_at, up = look_of(pose, 2.0)
        np.testing.assert_allclose(look_at - position, -2.0 * pose[:3, 2], atol=1e-12)
        np.testing.assert_allclose(up, pose[:3, 1])


def test_viewer_intrinsics_keep_the_field_of_view() -> None:
    intr = viewer_intrinsics(math.radians(50.0), 16 / 9, 72)
    assert (intr.width, intr.height) == (128, 72) and intr.fx == intr.fy and (intr.cx, intr.cy) == (64.0, 36.0)
    assert vertical_fov(intr) == pytest.approx(math.radians(50.0))
    # A coarser level of the same camera is the same camera on a coarser grid.
    coarse = viewer_intrinsics(math.radians(50.0), 16 / 9, 9)
    assert coarse.fy == pytest.approx(intr.fy / 8) and coarse.width == 16


# -- the develop of a cached frame ------------------------------------------------------------------


def _scene() -> SceneLook:
    # The frame is only read for a picked white, which these tests do not pick.
    plan = DevelopPlan(colour=ColourTransform.identity(), exposure_gain=1.0)
    return SceneLook(plan, (0.1, 1.0), None)  # type: ignore[arg-type]


def test_develop_frame_exposure_tonemap_and_depth() -> None:
    rng = np.random.default_rng(0)
    out = {
        "rgb": rng.uniform(0.0, 0.4, (6, 8, 3)).astype(np.float32),
        "depth": np.linspace(1.0, 10.0, 48, dtype=np.float32).reshape(6, 8),
        "first_depth": np.full((6, 8), np.nan, np.float32),
    }
    scene = _scene()
    base = develop_frame(out, scene, Look())
    brighter = develop_frame(out, scene, Look(ev=2.0))
    assert base.dtype == np.uint8 and base.shape == (6, 8, 3)
    assert np.all(brighter >= base) and brighter.mean() > base.mean() + 20
    reinhard = develop_frame(out, scene, Look(ev=2.0, tonemap="reinhard"))
    assert not np.array_equal(reinhard, brighter)
    depth = develop_frame(out, scene, Look(show="depth"))
    assert depth.shape == (6, 8, 3) and not np.array_equal(depth[0, 0], depth[-1, -1])
    # No surface found anywhere: black, not a colour.
    assert not develop_frame(out, scene, Look(show="first surface")).any()
    with pytest.raises(RawnerfError, match="no mask head"):
        develop_frame(out, scene, Look(show="object mask"))


def test_pixel_at_screen_positions() -> None:
    assert pixel_at((36, 48, 3), 0.0, 0.0) == (0, 0)
    assert pixel_at((36, 48), 0.5, 0.5) == (18, 24)
    assert pixel_at((36, 48), 1.0, 1.0) == (35, 47)
    assert pixel_at((36, 48), -0.2, 1.7) == (35, 0)


def test_next_free_name(tmp_path: Path) -> None:
    assert next_free_name(tmp_path, "view", ".exr") == "view_0000"
    (tmp_path / "view_0000.exr").write_bytes(b"")
    assert next_free_name(tmp_path, "view", ".exr") == "view_0001"


# -- the render worker -----------------------------------------------------------------------------


def test_render_worker_cancels_a_stale_render() -> None:
    """A new camera stops the render in progress between chunks; the newest one completes every level."""
    started, release = threading.Event(), threading.Event()
    chunks: list[tuple[float, int]] = []

    def render(params, pose, intr, keep_going, lens):  # noqa: ANN001, ANN202
        for chunk in range(4):
            if not keep_going():
                return None
            chunks.append((float(pose[0, 3]), chunk))
            if pose[0, 3] == 1.0:
                started.set()
                release.wait(5)
        return {"rgb": np.zeros((intr.height, intr.width, 3), np.float32)}

    shots: list[tuple[float, int]] = []
    worker = RenderWorker(render, None, 16, (4, 1), lambda shot, gen: shots.append((float(shot.world_from_cam[0, 3]), shot.level)))
    try:
        first = np.eye(4)
        first[0, 3] = 1.0
        worker.submit(Request(first, 1.0, 1.5))
        assert started.wait(5)
        second = np.eye(4)
        second[0, 3] = 2.0
        worker.submit(Request(second, 1.0, 1.5))
        release.set()
        deadline = time.monotonic() + 10
        while len(shots) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        worker.stop()
    # The first camera's render stopped after its first chunk; the second rendered both levels.
    assert [c for c in chunks if c[0] == 1.0] == [(1.0, 0)]
    assert shots == [(2.0, 4), (2.0, 1)]


def test_render_worker_drops_a_render_the_camera_left_during_its_last_chunk() -> None:
    """A render that completes after the camera moved (the move came inside its last chunk) is not shown."""
    in_last, release = threading.Event(), threading.Event()

    def render(params, pose, intr, keep_going, lens):  # noqa: ANN001, ANN202
        if not keep_going():
            return None
        if pose[0, 3] == 1.0:
            in_last.set()
            release.wait(5)  # the camera moves now, after the last check
        return {"rgb": np.zeros((intr.height, intr.width, 3), np.float32)}

    shots: list[float] = []
    worker = RenderWorker(render, None, 16, (1,), lambda shot, gen: shots.append(float(shot.world_from_cam[0, 3])))
    try:
        first, second = np.eye(4), np.eye(4)
        first[0, 3], second[0, 3] = 1.0, 2.0
        worker.submit(Request(first, 1.0, 1.5))
        assert in_last.wait(5)
        worker.submit(Request(second, 1.0, 1.5))
        release.set()
        deadline = time.monotonic() + 10
        while not shots and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
    finally:
        worker.stop()
    assert shots == [2.0]


# -- the command --------------------------------------------------------------------------------------


def test_view_command_loads_without_jax_and_refuses_a_non_run(tmp_path: Path) -> None:
    import subprocess
    import sys

    code = "import sys, rawnerf.cli.view; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    bad = subprocess.run([sys.executable, "-m", "rawnerf.cli.view", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines() == [f"rawnerf-view: error: {tmp_path}: not a rawnerf run directory (no config.json and checkpoints/)"]
