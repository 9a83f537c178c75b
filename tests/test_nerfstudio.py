"""nerfstudio reads our datasets: transforms.json parsed the way its ``nerfstudio-data`` parser does.

nerfstudio is not installed here: :func:`ns_parse` below does, step by step, what its
parser does with a transforms.json (read in nerfstudio-project/nerfstudio at commit
50e0e3c, 2025-07-28), written from that behaviour, not copied. What it mimics, by file
and lines:

- ``nerfstudio/data/dataparsers/nerfstudio_dataparser.py``
  - 92-97: ``--data`` is a folder (then ``transforms.json`` in it) or the JSON itself;
    every path is resolved against the JSON's folder;
  - 104-154: ``fl_x, fl_y, cx, cy, h, w`` are global when the top level has them, else
    each frame must (an assertion fails otherwise);
  - 124-131: frames are sorted by their resolved image path;
  - 171-188: ``mask_path`` resolved like images (downscale folder ``masks_N``); every
    frame has one or none does;
  - 194-206: with any of ``train_filenames``/``val_filenames``/``test_filenames``, the
    requested split's list must be there (RuntimeError), each entry, resolved, must be
    an image of the file (RuntimeError), and the split is those frames;
  - 268-271: ``camera_model`` must be a key of ``CAMERA_MODEL_TO_TYPE`` (cameras.py 55-69);
  - 321-340: ``applied_transform`` (3x4, stacked with ``[0, 0, 0, 1]``) and
    ``applied_scale`` (multiplied into the dataparser scale);
  - 461-491 (``_get_fname``): without ``--downscale-factor`` the first image is opened
    with PIL; a factor 2^k > 1 is used only while the image's longer side exceeds 1600
    and ``images_{2^k}/NAME`` exists; then paths are ``images_N/NAME``.
- ``nerfstudio/data/datasets/base_dataset.py`` 77-97 (``get_numpy_image``): PIL, uint8,
  (H, W, 3 or 4); 150-158: the mask must be the image's (H, W).
- ``nerfstudio/data/utils/data_utils.py`` 59-71: a mask is one channel, read as bool
  (nonzero: the pixel is used).
- ``nerfstudio/data/dataparsers/base_dataparser.py`` 169-207
  (``transform_poses_to_original_space``): undoing ``applied_scale`` then
  ``applied_transform`` gives the original poses.
- ``nerfstudio/cameras/cameras.py`` 293-313, 599-660, 782-787, 885-893: a ray leaves
  pixel (row, col) at (col + 0.5, row + 0.5) along ``((x - cx) / fx, -(y - cy) / fy,
  -1)`` turned by the camera-to-world rotation: OpenGL axes.

Not mimicked: nerfstudio's own re-orientation, centring and scaling of all the poses
together (``auto_orient_and_center_poses``), one similarity for every camera, which
changes nothing checked here.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rawnerf.dataset.format import load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.dataset.manifest import Frame
from rawnerf.dataset.nerfstudio import SceneDisplay, mask_codes, plan_scene_display
from rawnerf.isp.colour_dng import ColourTransform
from rawnerf.isp.develop import develop_display_codes
from rawnerf.poses.cameras import CameraPoses, Intrinsics, Similarity
from rawnerf.poses.formats import read_transforms_json, write_transforms_json
from rawnerf.rawio import read_exr
from rawnerf.synth.capture import make_capture, read_true_cameras, write_object_masks, write_true_poses
from rawnerf.synth.files import capture_files
from rawnerf.synth.presets import preset_by_name

# cameras.py 55-69: the camera models nerfstudio knows.
NS_CAMERA_MODELS = {"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "OPENCV_FISHEYE",
                    "EQUIRECTANGULAR", "OMNIDIRECTIONALSTEREO_L", "OMNIDIRECTIONALSTEREO_R", "VR180_L", "VR180_R",
                    "ORTHOPHOTO", "FISHEYE624"}  # fmt: skip
NS_MAX_AUTO_RESOLUTION = 1600
BINNED = (60, 80)  # (H, W) of the 160x120 mosaic


# --- nerfstudio's parser, by behaviour ----------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class NsParsed:
    """What nerfstudio's parser hands on for one split, before it re-centres the poses."""

    image_filenames: list[Path]
    mask_filenames: list[Path] | None
    camera_to_worlds: np.ndarray  # (N, 4, 4) as in the file (OpenGL)
    fx: np.ndarray  # (N,) each
    fy: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    width: np.ndarray
    height: np.ndarray
    camera_model: str
    downscale_factor: int
    applied_transform: np.ndarray | None  # (4, 4)
    applied_scale: float


def ns_parse(data: Path, split: str, downscale_factor: int | None = None) -> NsParsed:
    """nerfstudio's ``Nerfstudio._generate_dataparser_outputs(split)``, minus torch and re-centring."""
    if data.suffix == ".json":
        meta, data_dir = json.loads(data.read_text()), data.parent
    else:
        meta, data_dir = json.loads((data / "transforms.json").read_text()), data
    chosen: list[int] = []  # the downscale factor, fixed by the first path resolved

    def get_fname(file_path: Path, prefix: str = "images_") -> Path:
        if not chosen:
            if downscale_factor is None:
                with Image.open(data_dir / file_path) as probe:
                    longer = max(probe.size)
                df = 0
                # Halve while the image is too large and the next smaller copy exists.
                smaller = data_dir / f"{prefix}{2 ** (df + 1)}" / file_path.name
                while longer / 2**df > NS_MAX_AUTO_RESOLUTION and smaller.exists():
                    df += 1
                    smaller = data_dir / f"{prefix}{2 ** (df + 1)}" / file_path.name
                chosen.append(2**df)
            else:
                chosen.append(downscale_factor)
        if chosen[0] > 1:
            return data_dir / f"{prefix}{chosen[0]}" / file_path.name
        return data_dir / file_path

    fixed = {k: k in meta for k in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
    frames = [meta["frames"][i] for i in np.argsort([get_fname(Path(f["file_path"])) for f in meta["frames"]])]
    per_frame: dict[str, list[float]] = {k: [] for k in fixed}
    images, masks, poses = [], [], []
    for frame in frames:
        for key, is_fixed in fixed.items():
            if not is_fixed:
                assert key in frame, f"{key} not specified in frame"
                per_frame[key].append(float(frame[key]))
        images.append(get_fname(Path(frame["file_path"])))
        poses.append(np.array(frame["transform_matrix"], dtype=np.float64))
        if "mask_path" in frame:
            masks.append(get_fname(Path(frame["mask_path"]), "masks_"))
    assert not masks or len(masks) == len(images), "mask_path for every frame or none"
    has_lists = any(f"{s}_filenames" in meta for s in ("train", "val", "test"))
    if f"{split}_filenames" in meta:
        wanted = {get_fname(Path(x)) for x in meta[f"{split}_filenames"]}
        if wanted - set(images):
            raise RuntimeError(f"Some filenames for split {split} were not found: {wanted - set(images)}.")
        indices = [i for i, p in enumerate(images) if p in wanted]
    elif has_lists:
        raise RuntimeError(f"The dataset's list of filenames for split {split} is missing.")
    else:  # nerfstudio's default: eval_mode "fraction", 90 % train, evenly spaced
        n = len(images)
        train = np.linspace(0, n - 1, int(np.ceil(n * 0.9)), dtype=int)
        indices = list(train) if split == "train" else list(np.setdiff1d(np.arange(n), train))
    camera_model = meta.get("camera_model", "PINHOLE")
    assert camera_model in NS_CAMERA_MODELS, f"unknown camera model {camera_model}"

    def values(key: str) -> np.ndarray:
        return np.full(len(indices), float(meta[key])) if fixed[key] else np.array(per_frame[key])[indices]

    applied = None
    if "applied_transform" in meta:
        applied = np.vstack([np.array(meta["applied_transform"], dtype=np.float64), [0.0, 0.0, 0.0, 1.0]])
    return NsParsed(
        image_filenames=[images[i] for i in indices],
        mask_filenames=[masks[i] for i in indices] if masks else None,
        camera_to_worlds=np.stack(poses)[indices],
        fx=values("fl_x"), fy=values("fl_y"), cx=values("cx"), cy=values("cy"),
        width=values("w").astype(int), height=values("h").astype(int),
        camera_model=camera_model,
        downscale_factor=chosen[0],
        applied_transform=applied,
        applied_scale=float(meta.get("applied_scale", 1.0)),
    )  # fmt: skip


def ns_image(path: Path) -> np.ndarray:
    """base_dataset.py ``get_numpy_image``: (H, W, 3 or 4) uint8 through PIL."""
    with Image.open(path) as im:
        image = np.asarray(im)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] in (3, 4), (image.shape, image.dtype)
    return image


def ns_mask(path: Path) -> np.ndarray:
    """data_utils.py ``get_image_mask_tensor_from_path``: (H, W, 1) bool, one channel or an error."""
    with Image.open(path) as im:
        mask = np.asarray(im)[..., None].astype(bool)
    if mask.ndim != 3:
        raise ValueError("The mask image should have 1 channel")
    return mask


def ns_original_poses(c2w: np.ndarray, applied_transform: np.ndarray, applied_scale: float) -> np.ndarray:
    """base_dataparser.py ``transform_poses_to_original_space`` (OpenGL convention): saved -> original world."""
    out = np.array(c2w, dtype=np.float64)
    out[:, :3, 3] /= applied_scale
    return np.linalg.inv(applied_transform) @ out


def ns_ray_points(c2w: np.ndarray, k: NsParsed, i: int, rows: np.ndarray, cols: np.ndarray, z: np.ndarray) -> np.ndarray:
    """cameras.py: the point at depth ``z`` along the ray of pixel (rows, cols) of camera ``i`` (..., 3)."""
    x, y = cols + 0.5, rows + 0.5
    d = np.stack([(x - k.cx[i]) / k.fx[i], -(y - k.cy[i]) / k.fy[i], -np.ones_like(x)], axis=-1)
    return (d * z[..., None]) @ c2w[:3, :3].T + c2w[:3, 3]


def ns_project(c2w: np.ndarray, k: NsParsed, i: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inverse of :func:`ns_ray_points`: (column, row) pixel coordinates and depth of ``points``."""
    w2c = np.linalg.inv(c2w)
    p = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = -p[..., 2]
    return k.fx[i] * p[..., 0] / z + k.cx[i], -k.fy[i] * p[..., 1] / z + k.cy[i], z


# --- a dataset ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 views of the day-lit room, 160x120, shutter bracketed over 4 stops (1/64, 1/16, 1/4 s), true poses,
    masks of the ball and the crate."""
    preset = dataclasses.replace(
        preset_by_name("hdr-bracket"), views=6, test_views=0, width=160, height=120, jpeg=False, miscalibration=0.0,
        bracket_stops=(0.0, 2.0, 4.0),
    )  # fmt: skip
    out = tmp_path_factory.mktemp("cap") / "capture"
    make_capture(out, preset, seed=5)
    write_true_poses(out)
    write_object_masks(out, ("ball", "crate"))
    return out


@pytest.fixture(scope="module")
def dataset(capture: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "dataset"
    ingest(capture, out, IngestConfig(workers=1, holdout_every=3, masks=capture / "masks"))
    return out


def test_nerfstudio_finds_every_image_at_the_stated_size(dataset: Path) -> None:
    ds = load_dataset(dataset)
    splits = {s: ns_parse(dataset, s) for s in ("train", "val", "test")}
    assert ns_parse(dataset / "transforms.json", "train").image_filenames == splits["train"].image_filenames
    train, val, test = splits["train"], splits["val"], splits["test"]
    assert train.downscale_factor == 1 and train.camera_model == "PINHOLE"
    # The same frames as ours: train for train, our held-out frames for val and test.
    ours = {s: sorted(dataset / "images" / f"{f.name}.png" for f in ds.frames if f.split == s) for s in ("train", "test")}
    assert train.image_filenames == ours["train"] and len(ours["train"]) == 4
    assert val.image_filenames == test.image_filenames == ours["test"] and len(ours["test"]) == 2
    for parsed in splits.values():
        assert parsed.mask_filenames is not None
        for i, (image_path, mask_path) in enumerate(zip(parsed.image_filenames, parsed.mask_filenames)):
            image = ns_image(image_path)
            # w, h are the binned size, the size of the images and of our intrinsics.
            assert image.shape == (*BINNED, 3) == (parsed.height[i], parsed.width[i], 3)
            assert (parsed.fx[i], parsed.cx[i], parsed.cy[i]) == (ds.manifest.intrinsics.fx, 40.0, 30.0)
            mask = ns_mask(mask_path)
            assert mask.shape == (*BINNED, 1)
            # nerfstudio uses the pixels where any part is our object, and ignores the rest.
            k = [f.name for f in ds.frames].index(image_path.stem)
            np.testing.assert_array_equal(mask[..., 0], np.asarray(ds.masks[k]) > 0)
            assert 0 < mask.mean() < 0.5


def test_poses_are_opengl_and_map_back_to_the_source_world(dataset: Path, capture: Path) -> None:
    ds = load_dataset(dataset)
    parsed = ns_parse(dataset, "train")
    by_name = {f.name: f for f in ds.frames}
    for i, path in enumerate(parsed.image_filenames):
        np.testing.assert_array_equal(parsed.camera_to_worlds[i], by_name[path.stem].world_from_cam)
    # applied_transform/applied_scale undo our normalisation the way nerfstudio undoes them: the true poses.
    assert parsed.applied_transform is not None and parsed.applied_scale == ds.manifest.scene.normalisation.scale
    true = {v.name: v.world_from_cam for v in read_true_cameras(capture).frames}
    back = ns_original_poses(parsed.camera_to_worlds, parsed.applied_transform, parsed.applied_scale)
    np.testing.assert_allclose(back, np.stack([true[p.stem] for p in parsed.image_filenames]), atol=1e-9)
    # nerfstudio's rays (pixel centres, OpenGL axes) through the true depth of one view land where the
    # other views see the same depth; the true depth is in source units, applied_scale makes it ours.
    every = ns_parse(dataset, "train")
    names = [p.stem for p in every.image_filenames]
    depth = {n: read_exr(capture_files(capture).view(n).depth_z)[0][..., 0] * parsed.applied_scale for n in names}
    rows, cols = np.mgrid[0 : BINNED[0], 0 : BINNED[1]].astype(np.float64)
    for a, b in [(0, 1), (0, 3), (1, 2)]:
        points = ns_ray_points(every.camera_to_worlds[a], every, a, rows, cols, depth[names[a]])
        u, v, z = ns_project(every.camera_to_worlds[b], every, b, points)
        seen = (u >= 0) & (u < every.width[b]) & (v >= 0) & (v < every.height[b]) & (z > 0)
        assert seen.mean() > 0.8
        found = depth[names[b]][np.floor(v[seen]).astype(int), np.floor(u[seen]).astype(int)]
        # Occlusions and edges aside, the depths agree to 1 %.
        assert np.mean(np.abs(found - z[seen]) < 0.01 * z[seen]) > 0.7, (names[a], names[b])


def test_one_exposure_makes_a_surface_the_same_code_in_every_frame(dataset: Path, capture: Path) -> None:
    ds = load_dataset(dataset)
    parsed = ns_parse(dataset, "train")
    names = [p.stem for p in parsed.image_filenames]
    relative = {f.name: f.relative_exposure for f in ds.frames}
    depth = {n: read_exr(capture_files(capture).view(n).depth_z)[0][..., 0] * parsed.applied_scale for n in names}
    rows, cols = np.mgrid[0 : BINNED[0], 0 : BINNED[1]]
    compared = 0
    for a in range(len(names)):
        for b in range(len(names)):
            if relative[names[a]] >= relative[names[b]]:
                continue  # pairs shot 2 or 4 stops apart
            points = ns_ray_points(parsed.camera_to_worlds[a], parsed, a, rows, cols, depth[names[a]])
            u, v, z = ns_project(parsed.camera_to_worlds[b], parsed, b, points)
            seen = (u >= 0) & (u < BINNED[1]) & (v >= 0) & (v < BINNED[0]) & (z > 0)
            ub, vb = np.floor(u[seen]).astype(int), np.floor(v[seen]).astype(int)
            same = np.abs(depth[names[b]][vb, ub] - z[seen]) < 0.01 * z[seen]  # not occluded
            code_a = ns_image(parsed.image_filenames[a])[rows[seen][same], cols[seen][same]].astype(np.float64)
            code_b = ns_image(parsed.image_filenames[b])[vb[same], ub[same]].astype(np.float64)
            # Neither end clipped (the longer shutter saturates the window).
            usable = (code_a.max(-1) < 250) & (code_b.max(-1) < 250) & (code_a.min(-1) > 5) & (code_b.min(-1) > 5)
            assert usable.sum() > 500
            assert abs(code_a[usable].mean() - code_b[usable].mean()) < 3.0, (names[a], names[b])
            assert np.median(np.abs(code_a[usable] - code_b[usable])) <= 8.0
            compared += 1
    assert compared >= 4
    # Each image is isp's develop of the stored binned frame with the scene's plan, whose colour is the
    # reference frame's as-shot transform.
    display = plan_scene_display(ds.images, ds.frames, ds.manifest.exposure.reference_group)
    ref = next(f for f in ds.frames if f.exposure_group == ds.manifest.exposure.reference_group)
    assert display.reference == ref.name and ref.develop is not None
    np.testing.assert_array_equal(display.colour.rec709_from_camera, ref.develop.rec709_from_camera.astype(np.float32))
    for k, f in enumerate(ds.frames):
        rgb = np.asarray(ds.images[k], np.float32)
        codes = develop_display_codes(rgb, display.plan_for(f), 8, saturated=np.asarray(ds.saturated[k]))
        np.testing.assert_array_equal(ns_image(dataset / "images" / f"{f.name}.png"), codes)


def _frame(name: str, relative: float, group: int) -> Frame:
    return Frame(name=name, source=f"raw/{name}.dng", sha256="", split="train", exposure_time_s=relative / 100,
                 iso=100.0, f_number=4.0, relative_exposure=relative, exposure_group=group, cfa_pattern="RGGB",
                 black_level=((0.0, 0.0), (0.0, 0.0)), white_level=1.0, mean_signal=0.0, saturated_fraction=0.0,
                 problems=(), develop=None, metadata={}, world_from_cam=np.eye(4), near_far=None)  # fmt: skip


def test_scene_exposure_is_shared_not_per_frame() -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.01, 0.2, (64, 48, 3)).astype(np.float32)
    base[:16] = 0.8  # a bright window
    no_window = base.copy()
    no_window[:16] = 0.02  # the same room, the window out of view
    images = np.stack([base, 4 * base, no_window]).astype(np.float16)  # the second shot 2 stops longer
    frames = [_frame("A", 1.0, 0), _frame("B", 4.0, 1), _frame("C", 1.0, 0)]
    display = plan_scene_display(images, frames, reference_group=0)
    assert display.reference == "" and display.colour.method == "identity"  # no develop records: identity
    codes = [develop_display_codes(np.asarray(images[k], np.float32), display.plan_for(f), 8) for k, f in enumerate(frames)]
    # 2 stops more light, a quarter of the gain: the same codes (float16 storage rounds a few by one).
    assert np.abs(codes[0].astype(int) - codes[1]).max() <= 1
    # The frame without the window keeps the scene's exposure: its room is as bright as in the others
    # (a per-frame auto exposure would have brightened it several times).
    assert np.abs(codes[2][16:].astype(int) - codes[0][16:]).max() <= 1
    # The gain is the median of the frames' own auto exposures brought to relative exposure 1 (A, B: the
    # window's level; C alone would be exposed about 4 times brighter).
    own = 1.0 / np.percentile(np.stack([base, no_window]).reshape(2, -1), 97, axis=1)
    assert display.gain == pytest.approx(own[0], rel=1e-3) and own[1] > 3 * own[0]
    assert display.plan_for(frames[1]).exposure_gain == pytest.approx(display.gain / 4)
    np.testing.assert_array_equal(mask_codes(np.array([[0.0, 0.25], [1.0, 0.0]])), [[0, 255], [255, 0]])


def test_without_a_test_split_nerfstudio_evaluates_on_the_training_frames(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    ingest(capture, out, IngestConfig(workers=1, holdout_every=0))
    t = json.loads((out / "transforms.json").read_text())
    assert "mask_path" not in t["frames"][0] and not (out / "masks").exists()
    everything = sorted(out / "images" / f"IMG_{i:04d}.png" for i in range(6))
    for split in ("train", "val", "test"):
        assert ns_parse(out, split).image_filenames == everything  # nerfstudio's --eval-mode all


def test_writer_lists_and_reader_of_foreign_files(tmp_path: Path) -> None:
    k = Intrinsics(100.0, 100.0, 40.0, 30.0, 80, 60)
    m = np.eye(4)
    poses = CameraPoses(("a", "b"), np.stack([m, m]), (k, k), world_from_source=Similarity(2.0, np.eye(3), [1.0, 0.0, 0.0]))
    path = tmp_path / "transforms.json"
    files = ["images/a.png", "images/b.png"]
    with pytest.raises(ValueError, match="splits must be exactly train, val, test"):
        write_transforms_json(path, poses, files, splits={"train": files})
    with pytest.raises(ValueError, match="names 'images/c.png'"):
        write_transforms_json(path, poses, files, splits={"train": files, "val": ["images/c.png"], "test": []})
    with pytest.raises(ValueError, match="1 mask paths for 2 poses"):
        write_transforms_json(path, poses, files, mask_paths=["masks/a.png"])
    write_transforms_json(path, poses, files, mask_paths=["masks/a.png", "masks/b.png"],
                          splits={"train": files[:1], "val": files[1:], "test": files[1:]})  # fmt: skip
    data = json.loads(path.read_text())
    # x_new = 2 x + (1, 0, 0) = 2 (x + (0.5, 0, 0)): nerfstudio scales after the 3x4 transform.
    assert data["applied_transform"] == [[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    assert data["applied_scale"] == 2.0 and data["frames"][1]["mask_path"] == "masks/b.png"
    assert (data["train_filenames"], data["val_filenames"]) == (["images/a.png"], ["images/b.png"])
    back = read_transforms_json(path)
    assert back.names == tuple(files) and back.world_from_source.scale == 2.0
    # A file from ns-process-data: COLMAP's axes swap as applied_transform, masks, splits, no rawnerf keys.
    # Its poses are kept in its own saved frame (the similarity is rawnerf's own key only).
    frame = {"file_path": "images/frame_00001.png", "mask_path": "masks/frame_00001.png", "transform_matrix": m.tolist()}
    foreign = {"camera_model": "OPENCV", "fl_x": 500.0, "fl_y": 501.0, "cx": 320.0, "cy": 240.0, "w": 640, "h": 480,
               "k1": 0.01, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": [frame],
               "applied_transform": [[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0]], "train_filenames": [frame["file_path"]],
               "val_filenames": [], "test_filenames": []}  # fmt: skip
    path.write_text(json.dumps(foreign))
    read = read_transforms_json(path)
    assert read.names == ("images/frame_00001.png",) and read.intrinsics[0].k1 == 0.01
    np.testing.assert_array_equal(read.world_from_source.matrix(), np.eye(4))


def test_scene_display_plan_keeps_its_gain_per_frame() -> None:
    colour = ColourTransform.identity()
    display = SceneDisplay(colour=colour, gain=2.0)
    plan = display.plan_for(_frame("A", 0.5, 0))
    assert plan.exposure_gain == 4.0 and plan.colour is colour and plan.tonemap == "none"


def test_large_images_stay_at_full_size_without_downscaled_copies(tmp_path: Path) -> None:
    # An 18 Mpix camera's binned frames are 2592 px wide, over nerfstudio's 1600 px automatic limit: it
    # halves them only where an images_2/ copy exists, which ingest never writes.
    k = Intrinsics(2000.0, 2000.0, 1296.0, 866.0, 2592, 1732)
    poses = CameraPoses(("a",), np.eye(4)[None], (k,))
    write_transforms_json(tmp_path / "transforms.json", poses, ["images/a.png"])
    (tmp_path / "images").mkdir()
    Image.fromarray(np.zeros((1732, 2592, 3), np.uint8)).save(tmp_path / "images" / "a.png")
    parsed = ns_parse(tmp_path, "train")
    assert parsed.downscale_factor == 1 and parsed.image_filenames == [tmp_path / "images" / "a.png"]
    (tmp_path / "images_2").mkdir()
    Image.fromarray(np.zeros((866, 1296, 3), np.uint8)).save(tmp_path / "images_2" / "a.png")
    assert ns_parse(tmp_path, "train").image_filenames == [tmp_path / "images_2" / "a.png"]
