"""Synthetic defocus: thin-lens rays, the depth-aware preview, the synthetic thin-lens truth, the CLIs."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rawnerf.cli.develop import main as develop_main
from rawnerf.cli.synth import main as synth_main
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.field import FieldConfig, init_field
from rawnerf.nerf.model.images import make_image_renderer
from rawnerf.nerf.model.lens import ThinLens, lens_offsets, thin_lens_rays
from rawnerf.nerf.model.rays import pixel_rays, rays_to_ndc
from rawnerf.nerf.model.render import RenderConfig, SceneSpace
from rawnerf.nerf.model.sites import SiteLayout
from rawnerf.nerf.outputs.defocus import (
    autofocus_depth,
    circle_of_confusion,
    defocus_preview,
    disc_kernel,
    largest_coc,
    scene_lens,
)
from rawnerf.poses.cameras import Intrinsics
from rawnerf.rawio import read_exr
from rawnerf.synth.geometry import camera_from_fov, make_quad
from rawnerf.synth.render import render_geometry, render_sensor_radiance
from rawnerf.synth.rigs import ForwardFacingRig
from rawnerf.synth.scenes import Material, PointLight, Scene, SceneObject
from rawnerf.synth.textures import texture_from_image

from conftest import TrainedRun

INTR = Intrinsics(fx=20.0, fy=20.0, cx=8.0, cy=6.0, width=16, height=12)


def test_lens_offsets_cover_the_unit_disk_evenly() -> None:
    for s in (1, 2, 7, 8, 16, 64):
        xy = lens_offsets(s)
        assert xy.shape == (s, 2) and xy.dtype == np.float32
        assert np.all(np.hypot(xy[:, 0], xy[:, 1]) <= 1.0)
        if s > 1:
            # A uniform disk: E|x|^2 = 1/2, and no two points bunched.
            np.testing.assert_allclose(np.mean(np.sum(xy**2, axis=1)), 0.5, atol=1e-6)
            gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(s) * 9
            assert gaps.min() * np.sqrt(s) > 1.0
        tol = 1e-6 if s % 2 == 0 or s == 1 else 0.2
        np.testing.assert_allclose(xy.mean(axis=0), 0.0, atol=tol)
    np.testing.assert_array_equal(lens_offsets(16), lens_offsets(16))
    np.testing.assert_array_equal(lens_offsets(1), [[0.0, 0.0]])


def _pose(angle_deg: float = 20.0) -> np.ndarray:
    a = np.radians(angle_deg)
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    pose[:3, 3] = (0.3, -0.2, 0.5)
    return pose.astype(np.float32)


@pytest.mark.parametrize("xp", [np, jnp])
def test_thin_lens_rays_meet_at_the_focus_point_of_their_pixel(xp) -> None:  # noqa: ANN001
    pose = _pose()
    u, v = jnp.array([0.0, 7.5, 15.0]), jnp.array([0.0, 6.0, 11.0])
    o, d = pixel_rays(INTR, jnp.broadcast_to(pose, (3, 4, 4)), u, v)
    o, d = xp.asarray(np.asarray(o)), xp.asarray(np.asarray(d))
    lens = ThinLens(2.5, 0.2, 8)
    o_l, d_l = thin_lens_rays(o[:, None], d[:, None], pose, lens_offsets(8)[None], lens.focus_distance, lens.aperture_radius)
    o_l = np.broadcast_to(np.asarray(o_l), (3, 8, 3))
    d_l = np.asarray(d_l)
    focus = np.asarray(o + 2.5 * d)
    np.testing.assert_allclose(o_l + 2.5 * d_l, np.broadcast_to(focus[:, None], (3, 8, 3)), atol=1e-5)
    # Origins on the lens disc in the camera's x-y plane; camera-space z of the directions stays -1.
    cam = (d_l @ pose[:3, :3])[..., 2]
    np.testing.assert_allclose(cam, -1.0, atol=1e-6)
    offset = (o_l - np.asarray(o)[:, None]) @ pose[:3, :3]
    assert np.all(np.abs(offset[..., 2]) < 1e-6) and np.all(np.hypot(offset[..., 0], offset[..., 1]) <= 0.2 + 1e-6)
    # No aperture: the pinhole rays.
    o0, d0 = thin_lens_rays(o, d, pose, np.array([0.3, -0.4], np.float32), 2.5, 0.0)
    np.testing.assert_array_equal(np.asarray(d0), np.asarray(d))


def test_ndc_lens_rays_still_meet_on_the_focus_plane() -> None:
    """NDC moves each origin along its ray to the near plane: a lens origin must survive it."""
    pose = np.eye(4, dtype=np.float32)
    o, d = pixel_rays(INTR, jnp.broadcast_to(pose, (2, 4, 4)), jnp.array([2.0, 12.0]), jnp.array([3.0, 9.0]))
    focus, near = 3.0, 1.0
    o_l, d_l = thin_lens_rays(o[:, None], d[:, None], pose, jnp.asarray(lens_offsets(16))[None], focus, 0.15)
    o_l = jnp.broadcast_to(o_l, (2, 16, 3)).reshape(-1, 3)
    o_n, d_n = rays_to_ndc(o_l, d_l.reshape(-1, 3), INTR, near)
    z_ndc = 1.0 - 2.0 * near / focus  # world z = -focus
    t = (z_ndc - o_n[:, 2]) / d_n[:, 2]
    pts = np.asarray(o_n + t[:, None] * d_n).reshape(2, 16, 3)
    np.testing.assert_allclose(pts, np.broadcast_to(pts[:, :1], pts.shape), atol=1e-5)
    o_p, d_p = rays_to_ndc(o, d, INTR, near)
    centre = np.asarray(o_p + ((z_ndc - o_p[:, 2]) / d_p[:, 2])[:, None] * d_p)
    np.testing.assert_allclose(pts[:, 0], centre, atol=1e-5)


def test_lens_renderer_with_no_aperture_is_the_pinhole_render() -> None:
    cfg = ModelConfig(field=FieldConfig(resolution=(4, 4, 4), features=4, hidden=8), render=RenderConfig(samples=6),
                      sites=SiteLayout.from_cfa("RGGB"))  # fmt: skip
    space = SceneSpace("ndc", 1.0, 10.0, INTR, start=1.0)
    params = init_field(jax.random.PRNGKey(0), cfg.field)
    # A freshly initialised field is nearly uniform: random weights give it structure to blur.
    leaves, tree = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(1), len(leaves))
    params = jax.tree_util.tree_unflatten(tree, [x + jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)])
    pose = _pose(5.0)
    pinhole = make_image_renderer(cfg, space)(params, pose)
    render = make_image_renderer(cfg, space, chunk=60, lens=ThinLens(3.0, 0.0, 4))
    flat = render(params, pose)
    assert set(flat) == set(pinhole)
    for key in pinhole:
        np.testing.assert_allclose(flat[key], pinhole[key], atol=1e-6, err_msg=key)
    # Another focus and aperture (same sample count): blurred radiance, the pinhole's geometry.
    wide = render(params, pose, ThinLens(1.5, 0.3, 4))
    np.testing.assert_allclose(wide["depth"], pinhole["depth"], atol=1e-6)
    assert np.abs(wide["rgb"] - pinhole["rgb"]).max() > 1e-2 * np.abs(pinhole["rgb"]).max()
    with pytest.raises(ValueError, match="4 lens samples"):
        render(params, pose, ThinLens(1.5, 0.3, 8))


# --- the synthetic truth on a flat checkerboard -------------------------------------------------


def _checker_scene(depth_m: float, tile_m: float = 0.2) -> Scene:
    """A lit checkerboard facing a camera at the origin, ``depth_m`` down -z, with a bright lamp dot."""
    # One texel a square, larger than any pixel's footprint: every ray reads the finest level, so a
    # lens ray and the pinhole ray that meet on the board read the same value (no mip level between).
    side = 8
    yy, xx = np.mgrid[0:side, 0:side]
    image = np.where((yy + xx) % 2 == 0, 0.8, 0.1).astype(np.float32)
    board = texture_from_image(np.repeat(image[..., None], 3, axis=-1), tile_m=8 * tile_m)
    quad = make_quad((0.0, 0.0, -depth_m), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 20.0, 20.0)
    obj = SceneObject("board", 1, quad, Material(albedo=board))
    light = PointLight("key", np.array([0.0, 0.0, 0.0]), np.full(3, 4.0 * depth_m**2, np.float32), casts_shadows=False)
    rig = ForwardFacingRig((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.1)
    return Scene("checker", "test checkerboard", (obj,), (light,), np.zeros(3, np.float32), rig)


def _camera(width: int = 64, height: int = 48):
    return camera_from_fov(width, height, 60.0, np.eye(4))


def _detail(image: np.ndarray) -> float:
    """Mean squared horizontal and vertical differences of the luminance (high-frequency energy), inner part."""
    y = image[6:-6, 6:-6].mean(axis=-1)
    return float(np.mean(np.diff(y, axis=0) ** 2) + np.mean(np.diff(y, axis=1) ** 2))


def test_a_plane_at_the_focus_distance_renders_sharp() -> None:
    scene, cam = _checker_scene(2.0), _camera()
    pinhole = render_sensor_radiance(scene, cam)
    focused = render_sensor_radiance(scene, cam, lens=ThinLens(2.0, 0.2, 16))
    np.testing.assert_allclose(focused, pinhole, rtol=1e-4, atol=1e-5)
    # The truth with no aperture (or one lens ray) is the pinhole truth, exactly.
    np.testing.assert_array_equal(render_sensor_radiance(scene, cam, lens=ThinLens(1.0, 0.0, 16)), pinhole)
    np.testing.assert_array_equal(render_sensor_radiance(scene, cam, lens=ThinLens(1.0, 0.3, 1)), pinhole)


def test_blur_grows_with_the_aperture() -> None:
    scene, cam = _checker_scene(2.0), _camera()
    details = [_detail(render_sensor_radiance(scene, cam, lens=ThinLens(1.0, r, 24))) for r in (0.0, 0.02, 0.05, 0.1)]
    assert all(a > b for a, b in zip(details, details[1:])), details
    assert details[-1] < 0.5 * details[0]


def test_preview_matches_the_thin_lens_truth_on_a_plane() -> None:
    """One depth, so the preview's disc scatter is the whole answer: it must match the traced lens."""
    scene, cam = _checker_scene(2.0), _camera(96, 72)
    lens = ThinLens(1.0, 0.1, 64)
    truth = render_sensor_radiance(scene, cam, lens=lens)
    pinhole = render_sensor_radiance(scene, cam)
    depth = render_geometry(scene, cam).z
    intr = Intrinsics(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    preview = defocus_preview(pinhole, depth, lens, intr)
    coc = largest_coc(lens, intr, 2.0, 2.0)
    np.testing.assert_allclose(coc, cam.fx * 0.1 * 0.5, rtol=1e-5)
    inner = (slice(8, -8), slice(8, -8))
    err = np.sqrt(np.mean((preview[inner] - truth[inner]) ** 2))
    blur = np.sqrt(np.mean((pinhole[inner] - truth[inner]) ** 2))
    assert err < 0.2 * blur, (err, blur)


def test_preview_circle_of_confusion_and_energy() -> None:
    lens = ThinLens(2.0, 0.05, 1)
    assert circle_of_confusion(np.array([2.0]), lens, 100.0)[0] == 0.0
    np.testing.assert_allclose(circle_of_confusion(np.array([1.0, 4.0, np.inf]), lens, 100.0), [-2.5, 1.25, 2.5], rtol=1e-6)
    # In focus: untouched.
    rgb = np.random.default_rng(0).random((20, 24, 3)).astype(np.float32)
    np.testing.assert_array_equal(defocus_preview(rgb, np.full((20, 24), 2.0), lens, INTR), rgb)
    # A highlight out of focus blooms into a disc of its circle of confusion, its energy kept.
    intr = Intrinsics(100.0, 100.0, 20.0, 20.0, 40, 40)
    dot = np.zeros((40, 40, 3), np.float32)
    dot[20, 20] = 1000.0
    depth = np.full((40, 40), 4.0)
    out = defocus_preview(dot, depth, ThinLens(2.0, 0.08, 1), intr)  # radius 100 x 0.08 x 1/4 = 2 px
    np.testing.assert_allclose(out.sum(axis=(0, 1)), dot.sum(axis=(0, 1)), rtol=1e-3)
    # A uniform disc of radius r has E|x|^2 = r^2 / 2 about its centre.
    yy, xx = np.mgrid[0:40, 0:40]
    w = out[..., 0] / out[..., 0].sum()
    assert abs(np.sum(w * xx) - 20) < 1e-3 and abs(np.sum(w * yy) - 20) < 1e-3
    np.testing.assert_allclose(np.sqrt(2 * np.sum(w * ((xx - 20) ** 2 + (yy - 20) ** 2))), 2.0, rtol=0.1)
    assert disc_kernel(0.3, 0.3).shape == (1, 1)
    np.testing.assert_allclose(disc_kernel(3.0, 1.5).sum(), 1.0)


def test_autofocus_reads_the_centre() -> None:
    depth = np.full((50, 60), 5.0)
    depth[20:30, 24:36] = 1.5
    assert autofocus_depth(depth) == 1.5


# --- units and the command lines --------------------------------------------------------------


def test_lens_in_scene_units_follows_the_normalisation() -> None:
    """A lens in metres and the same lens in a dataset's scene units focus on the same world point."""
    from rawnerf.poses.cameras import Similarity

    rot = _pose(30.0)[:3, :3].astype(np.float64)
    norm = Similarity(0.37, rot, np.array([0.1, -2.0, 0.4]))
    pose_m = _pose(-15.0).astype(np.float64)
    pose_s = norm.matrix() @ pose_m
    pose_s[:3, :3] /= norm.scale  # a camera's rotation stays orthonormal
    lens_m = ThinLens(3.0, 0.05, 8)
    lens_s = scene_lens(lens_m, norm)
    assert lens_s.focus_distance == pytest.approx(3.0 * 0.37) and lens_s.aperture_radius == pytest.approx(0.05 * 0.37)
    xy = lens_offsets(8)
    for pose, lens in ((pose_m, lens_m), (pose_s, lens_s)):
        o, d = pixel_rays(INTR, jnp.broadcast_to(jnp.asarray(pose, jnp.float32), (1, 4, 4)), jnp.array([3.0]), jnp.array([9.0]))
        o_l, d_l = thin_lens_rays(np.asarray(o)[:, None], np.asarray(d)[:, None], pose, xy[None], lens.focus_distance,
                                  lens.aperture_radius)  # fmt: skip
        pts = np.asarray(o_l + lens.focus_distance * d_l).reshape(-1, 3)
        origins = np.broadcast_to(np.asarray(o_l), (1, 8, 3)).reshape(-1, 3)
        if lens is lens_m:
            focus_m, origins_m = pts, origins
    to_scene = lambda x: norm.scale * x @ norm.rotation.T + norm.translation  # noqa: E731
    np.testing.assert_allclose(pts, to_scene(focus_m), atol=1e-4)
    np.testing.assert_allclose(origins, to_scene(origins_m), atol=1e-5)


def test_defocus_flags_on_a_raw_file_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    raw = tmp_path / "IMG_0001.dng"
    raw.write_bytes(b"not really a dng")
    with pytest.raises(SystemExit) as info:
        develop_main([str(raw), "-o", str(tmp_path / "out.png"), "--aperture", "0.05", "--focus-distance", "2"])
    assert info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--aperture, --focus-distance" in err and "not a run directory" in err


def test_synth_writes_thin_lens_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cap"
    with pytest.raises(SystemExit) as info:
        synth_main([str(out), "--views", "2", "--test-views", "1", "--width", "64", "--height", "48", "--no-jpeg",
                    "--focus-distance", "3", "--aperture", "0.05", "--lens-samples", "4"])  # fmt: skip
    assert info.value.code == 0
    assert "thin-lens truth" in capsys.readouterr().out
    image, attrs = read_exr(out / "ground_truth" / "test" / "TEST_0000_defocus.exr")
    sharp, _ = read_exr(out / "ground_truth" / "test" / "TEST_0000_camera_rgb.exr")
    assert image.shape == sharp.shape == (24, 32, 3)
    assert attrs["rawnerf:aperture_radius_m"] == pytest.approx(0.05)
    # The static scene at the reference exposure: as bright as the pinhole truth overall, but not the same.
    assert abs(image.mean() / sharp.mean() - 1) < 0.05 and np.abs(image - sharp).max() > 1e-3
    with pytest.raises(SystemExit) as info:
        synth_main([str(tmp_path / "other"), "--aperture", "0.05"])
    assert info.value.code == 1
    assert "needs both --focus-distance and --aperture" in capsys.readouterr().err


def test_develop_renders_a_run_through_a_lens(
    tiny_dataset: Path, tiny_run: TrainedRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert tiny_run.code == 0
    run = tiny_run.run_dir
    frames = json.loads((tiny_dataset / "manifest.json").read_text())["images"]
    name = next(f["name"] for f in frames if f["split"] == "test")
    capsys.readouterr()
    out = tmp_path / "bokeh"
    with pytest.raises(SystemExit) as info:
        develop_main([str(run), "-o", str(out), "--aperture", "0.05", "--lens-samples", "2", "--defocus", "preview"])
    assert info.value.code == 0
    printed = capsys.readouterr().out
    assert "auto-focus" in printed and "depth-aware preview" in printed and "largest circle of confusion" in printed
    rgb, _ = read_exr(out / f"{name}.exr")
    depth, _ = read_exr(out / f"{name}_depth.exr")
    assert rgb.shape == (72, 96, 3) and depth.shape[:2] == (72, 96) and np.isfinite(rgb).all()
    with pytest.raises(SystemExit) as info:
        develop_main([str(run), "-o", str(tmp_path / "rays"), "--aperture", "0.05", "--focus-distance", "2",
                      "--lens-samples", "2"])  # fmt: skip
    assert info.value.code == 0
    printed = capsys.readouterr().out
    assert "focus distance 2, aperture radius 0.05 scene units, 2 rays per pixel" in printed and "auto-focus" not in printed
    traced, _ = read_exr(tmp_path / "rays" / f"{name}.exr")
    assert traced.shape == rgb.shape and np.isfinite(traced).all()
    with pytest.raises(SystemExit) as info:
        develop_main([str(run), "-o", str(out), "--aperture", "-1"])
    assert info.value.code == 1
    assert "--aperture -1.0 must be a positive lens radius" in capsys.readouterr().err
