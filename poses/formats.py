"""Pose files in and out: COLMAP sparse models, LLFF ``poses_bounds.npy``, nerfstudio ``transforms.json``.

Every reader returns a :class:`~rawnerf.poses.cameras.CameraPoses` in rawnerf's
conventions (OpenGL camera-to-world, pixels with the origin at the image corner);
the file's own world frame is kept as it is (``world_from_source`` is identity,
except for a transforms.json written by rawnerf, which records its normalisation).

- COLMAP (:func:`read_colmap_model`, :func:`poses_from_reconstruction`): a sparse
  model folder (``cameras``/``images``/``points3D``, ``.bin`` or ``.txt``), read with
  pycolmap. ``cam_from_world`` is world-to-camera in OpenCV axes (a property before
  pycolmap 3.12, a method since; both work). Per-image bounds come from the points
  each image observes (:func:`~rawnerf.poses.conventions.bounds_from_points`).
- LLFF (:func:`read_poses_bounds`, :func:`write_poses_bounds`): an (N, 17) float64
  array; each row is a 3x5 matrix, row-major, ``[R | centre | (height, width,
  focal)]`` with R's columns the camera's (down, right, backwards) axes in world
  coordinates, then near and far. Rows follow the sorted image file names of the
  capture, and the file does not name its images: the caller supplies the names.
- nerfstudio (:func:`read_transforms_json`, :func:`write_transforms_json`):
  ``frames[i].transform_matrix`` is the 4x4 OpenGL camera-to-world, ``file_path``
  names the image (relative to the JSON's folder: nerfstudio resolves it there);
  intrinsics ``fl_x, fl_y, cx, cy, w, h`` (and ``k1, k2, p1, p2`` for
  ``camera_model: "OPENCV"``) sit at the top level when shared or in each frame.
  A Blender-style ``camera_angle_x`` with ``w`` also works. The writer records the
  similarity already applied to the source's world as nerfstudio's
  ``applied_transform`` (3x4 ``[R | t / s]``) and ``applied_scale`` (``s``): saved
  = ``applied_scale * applied_transform @ source``, which is how nerfstudio undoes
  them (``transform_poses_to_original_space``); optionally per-frame ``mask_path``
  and the ``train_filenames``/``val_filenames``/``test_filenames`` lists. rawnerf
  adds ``rawnerf_near_far`` per frame and ``rawnerf_world_from_source`` at the top
  level (the same similarity, exactly), which other tools ignore; the reader takes
  the similarity from that key only, so a foreign file's poses stay in its own saved
  frame. Writing then reading gives back the same numbers bit for bit (JSON keeps
  float64 exactly).

:func:`read_poses` picks the reader from what a path holds, including a folder laid
out like the RawNeRF reference scenes (``raw/*.dng``, ``sparse/0``,
``poses_bounds.npy``). :func:`match_by_stem` pairs poses with image names that
differ only in folder and extension (``IMG_0001.JPG`` -> ``IMG_0001.dng``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..rawio import RawnerfError, atomic_output, write_json
from .cameras import CameraPoses, Intrinsics, Similarity
from .conventions import bounds_from_points, invert_rigid, llff_to_opengl, opencv_to_opengl, opengl_to_llff

PathLike = str | os.PathLike[str]

_COLMAP_FILES = ("cameras.bin", "cameras.txt")


# --- COLMAP ---------------------------------------------------------------------------------------


def intrinsics_from_colmap_camera(camera: Any) -> Intrinsics:
    """A ``pycolmap.Camera`` -> :class:`Intrinsics` (perspective models up to OPENCV only)."""
    model = camera.model.name if hasattr(camera.model, "name") else str(camera.model)
    p = [float(v) for v in camera.params]
    w, h = int(camera.width), int(camera.height)
    if model == "SIMPLE_PINHOLE":
        return Intrinsics(p[0], p[0], p[1], p[2], w, h)
    if model == "PINHOLE":
        return Intrinsics(p[0], p[1], p[2], p[3], w, h)
    if model == "SIMPLE_RADIAL":
        return Intrinsics(p[0], p[0], p[1], p[2], w, h, k1=p[3])
    if model == "RADIAL":
        return Intrinsics(p[0], p[0], p[1], p[2], w, h, k1=p[3], k2=p[4])
    if model == "OPENCV":
        return Intrinsics(p[0], p[1], p[2], p[3], w, h, k1=p[4], k2=p[5], p1=p[6], p2=p[7])
    raise ValueError(
        f"camera model {model} is not supported (use a pinhole, radial or OPENCV model, or undistort first)"
    )


def _cam_from_world_matrix(image: Any) -> np.ndarray:
    """(4, 4) world-to-camera (OpenCV axes) of a ``pycolmap.Image``, any pycolmap version."""
    pose = image.cam_from_world
    if callable(pose):  # pycolmap >= 3.12: a method; before: a property
        pose = pose()
    m = np.eye(4)
    m[:3, :4] = np.asarray(pose.matrix(), dtype=np.float64)
    return m


def poses_from_reconstruction(
    reconstruction: Any, name_of: dict[str, str] | None = None, percentiles: tuple[float, float] = (0.1, 99.9)
) -> CameraPoses:
    """The registered images of a ``pycolmap.Reconstruction`` as :class:`CameraPoses`.

    Images are sorted by name. ``name_of`` renames COLMAP image names (images left
    out of it keep theirs). Points are the model's 3D points; bounds come from the
    points each image observes, at ``percentiles``.
    """
    name_of = name_of or {}
    images = sorted(
        (img for img in reconstruction.images.values() if img.has_pose), key=lambda img: name_of.get(img.name, img.name)
    )
    point_ids = sorted(reconstruction.points3D.keys())
    index_of = {pid: k for k, pid in enumerate(point_ids)}
    points = np.array([reconstruction.points3D[pid].xyz for pid in point_ids], dtype=np.float64).reshape(-1, 3)
    cam_from_world = np.stack([_cam_from_world_matrix(img) for img in images]) if images else np.zeros((0, 4, 4))
    world_from_cam = opencv_to_opengl(invert_rigid(cam_from_world))
    intrinsics_of: dict[int, Intrinsics] = {}
    intrinsics = []
    visible = []
    for img in images:
        if img.camera_id not in intrinsics_of:
            intrinsics_of[img.camera_id] = intrinsics_from_colmap_camera(reconstruction.cameras[img.camera_id])
        intrinsics.append(intrinsics_of[img.camera_id])
        seen = [index_of[p.point3D_id] for p in img.points2D if p.has_point3D() and p.point3D_id in index_of]
        visible.append(np.array(seen, dtype=np.int64))
    bounds = bounds_from_points(world_from_cam, points, visible, percentiles) if len(points) and images else None
    return CameraPoses(
        names=tuple(name_of.get(img.name, img.name) for img in images),
        world_from_cam=world_from_cam,
        intrinsics=tuple(intrinsics),
        points=points if len(points) else None,
        bounds=bounds,
    )


def find_colmap_model(path: PathLike) -> Path | None:
    """The sparse model folder at or under ``path`` (itself, ``0``, ``sparse/0`` or ``sparse``), or None."""
    path = Path(path)
    for candidate in (path, path / "0", path / "sparse" / "0", path / "sparse"):
        if any((candidate / f).is_file() for f in _COLMAP_FILES):
            return candidate
    return None


def read_colmap_model(sparse_dir: PathLike) -> CameraPoses:
    """Reads a COLMAP sparse model folder (binary or text) -> :class:`CameraPoses` (COLMAP image names)."""
    import pycolmap

    model_dir = find_colmap_model(sparse_dir)
    if model_dir is None:
        raise RawnerfError(sparse_dir, "no COLMAP sparse model here (expected cameras.bin/.txt, images, points3D)")
    try:
        reconstruction = pycolmap.Reconstruction(str(model_dir))
    except Exception as err:  # pycolmap raises bare RuntimeErrors with C++ messages
        raise RawnerfError(model_dir, f"cannot read the COLMAP model: {err}") from None
    try:
        poses = poses_from_reconstruction(reconstruction)
    except ValueError as err:
        raise RawnerfError(model_dir, str(err)) from None
    if len(poses) == 0:
        raise RawnerfError(model_dir, "the COLMAP model has no registered images")
    return poses


# --- LLFF poses_bounds.npy ------------------------------------------------------------------------


def read_poses_bounds(path: PathLike, image_names: Sequence[str]) -> CameraPoses:
    """Reads LLFF's ``poses_bounds.npy`` -> :class:`CameraPoses` named ``image_names`` (in row order).

    The principal point is taken as the image centre (LLFF stores only height,
    width and one focal length).
    """
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise RawnerfError(path, f"cannot read poses_bounds.npy: {err}") from None
    if array.ndim != 2 or array.shape[1] != 17:
        raise RawnerfError(path, f"poses_bounds.npy must be (N, 17), got {array.shape}")
    if len(image_names) != array.shape[0]:
        raise RawnerfError(
            path,
            f"{array.shape[0]} poses for {len(image_names)} images; LLFF files hold one row per registered "
            "image in sorted file-name order, so they must match exactly (drop the unposed images or use sparse/0)",
        )
    array = array.astype(np.float64)
    matrices = array[:, :15].reshape(-1, 3, 5)
    if not np.all(np.isfinite(array)):
        raise RawnerfError(path, "poses_bounds.npy holds NaN or infinite values")
    intrinsics = []
    for h, w, f in matrices[:, :, 4]:
        width, height = int(round(w)), int(round(h))
        intrinsics.append(Intrinsics(float(f), float(f), width / 2.0, height / 2.0, width, height))
    return CameraPoses(
        names=tuple(image_names),
        world_from_cam=llff_to_opengl(matrices[:, :, :4]),
        intrinsics=tuple(intrinsics),
        bounds=array[:, 15:17],
    )


def write_poses_bounds(path: PathLike, poses: CameraPoses) -> None:
    """Writes ``poses`` as LLFF's (N, 17) ``poses_bounds.npy`` (atomically), rows in ``poses.names`` order.

    Needs bounds; LLFF keeps one focal length, so fx and fy are averaged.
    """
    if poses.bounds is None:
        raise ValueError("poses_bounds.npy needs near/far bounds; these poses have none")
    hwf = np.array([[k.height, k.width, 0.5 * (k.fx + k.fy)] for k in poses.intrinsics], dtype=np.float64)
    matrices = np.concatenate([opengl_to_llff(poses.world_from_cam), hwf[:, :, None]], axis=2)
    array = np.concatenate([matrices.reshape(-1, 15), poses.bounds], axis=1)
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, array, allow_pickle=False)


# --- nerfstudio transforms.json -------------------------------------------------------------------

_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "p1", "p2")
_DISTORTION_KEYS = ("k1", "k2", "p1", "p2")


def _intrinsics_from_json(entry: dict[str, Any], defaults: dict[str, Any], path: PathLike) -> Intrinsics:
    values = {**defaults, **{k: entry[k] for k in _INTRINSIC_KEYS + ("camera_angle_x", "camera_angle_y") if k in entry}}
    model = entry.get("camera_model", defaults.get("camera_model", "OPENCV"))
    if model not in ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE"):
        raise RawnerfError(path, f"camera_model {model!r} is not supported (OPENCV or PINHOLE only; undistort first)")
    if "w" not in values or "h" not in values:
        raise RawnerfError(path, "transforms.json gives no image size (w, h)")
    w, h = int(values["w"]), int(values["h"])
    if "fl_x" not in values and "camera_angle_x" in values:
        values["fl_x"] = 0.5 * w / math.tan(0.5 * float(values["camera_angle_x"]))
    if "fl_y" not in values and "camera_angle_y" in values:
        values["fl_y"] = 0.5 * h / math.tan(0.5 * float(values["camera_angle_y"]))
    if "fl_x" not in values:
        raise RawnerfError(path, "transforms.json gives no focal length (fl_x or camera_angle_x)")
    fx = float(values["fl_x"])
    fy = float(values.get("fl_y", fx))
    distortion = {k: float(values.get(k, 0.0)) for k in _DISTORTION_KEYS} if model == "OPENCV" else {}
    return Intrinsics(fx, fy, float(values.get("cx", w / 2.0)), float(values.get("cy", h / 2.0)), w, h, **distortion)


def read_transforms_json(path: PathLike) -> CameraPoses:
    """Reads a nerfstudio / instant-ngp ``transforms.json`` -> :class:`CameraPoses` named by ``file_path``."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError) as err:
        raise RawnerfError(path, f"cannot read transforms.json: {err}") from None
    frames = data.get("frames") if isinstance(data, dict) else None
    if not frames:
        raise RawnerfError(path, "transforms.json has no frames")
    defaults = {k: data[k] for k in _INTRINSIC_KEYS + ("camera_angle_x", "camera_angle_y", "camera_model") if k in data}
    names, matrices, intrinsics, bounds = [], [], [], []
    for k, frame in enumerate(frames):
        if "file_path" not in frame or "transform_matrix" not in frame:
            raise RawnerfError(path, f"frame {k} lacks file_path or transform_matrix")
        m = np.asarray(frame["transform_matrix"], dtype=np.float64)
        if m.shape == (3, 4):
            m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise RawnerfError(path, f"frame {k} ({frame['file_path']}): transform_matrix must be a finite 4x4")
        names.append(str(frame["file_path"]))
        matrices.append(m)
        intrinsics.append(_intrinsics_from_json(frame, defaults, path))
        bounds.append(frame.get("rawnerf_near_far"))
    if len(set(names)) != len(names):
        raise RawnerfError(path, "two frames share a file_path")
    similarity = Similarity.identity()
    if "rawnerf_world_from_source" in data:
        s = data["rawnerf_world_from_source"]
        similarity = Similarity(s["scale"], s["rotation"], s["translation"])
    return CameraPoses(
        names=tuple(names),
        world_from_cam=np.stack(matrices),
        intrinsics=tuple(intrinsics),
        bounds=np.array(bounds, dtype=np.float64) if all(b is not None for b in bounds) else None,
        world_from_source=similarity,
    )


def _intrinsics_to_json(k: Intrinsics) -> dict[str, Any]:
    entry: dict[str, Any] = {"fl_x": k.fx, "fl_y": k.fy, "cx": k.cx, "cy": k.cy, "w": k.width, "h": k.height}
    if not k.is_pinhole:
        entry.update({"k1": k.k1, "k2": k.k2, "p1": k.p1, "p2": k.p2})
    return entry


#: The split lists nerfstudio reads; a file that has one of them must have all three.
NERFSTUDIO_SPLITS = ("train", "val", "test")


def _applied_transform(s: Similarity) -> tuple[list[list[float]], float]:
    """nerfstudio's (3, 4) ``applied_transform`` and ``applied_scale`` of ``x_new = s R x + t``.

    nerfstudio scales after the rigid part: ``x_new = scale * (R x + t / scale)``.
    """
    matrix = np.concatenate([s.rotation, (s.translation / s.scale)[:, None]], axis=1)
    return matrix.tolist(), s.scale


def write_transforms_json(
    path: PathLike,
    poses: CameraPoses,
    file_paths: Sequence[str] | None = None,
    *,
    mask_paths: Sequence[str] | None = None,
    splits: Mapping[str, Sequence[str]] | None = None,
) -> None:
    """Writes ``poses`` as a nerfstudio ``transforms.json`` (atomically).

    Args:
        path: the output file.
        poses: the cameras; OpenGL camera-to-world goes out as ``transform_matrix``,
            ``poses.world_from_source`` as ``applied_transform``/``applied_scale``.
        file_paths: per image, the ``file_path`` to write (relative to the json's
            folder, by nerfstudio's rule); default: ``poses.names``.
        mask_paths: per image, its ``mask_path`` (relative to the json's folder);
            None for none. nerfstudio wants every frame masked or none.
        splits: ``{"train": [...], "val": [...], "test": [...]}``, each a list of
            ``file_paths`` entries, written as ``train_filenames`` etc.; None lets
            nerfstudio split by itself.

    Raises:
        ValueError: lists whose lengths differ from the poses, a split that is
            missing or unknown, or a split entry that names no frame.
    """
    file_paths = [str(f) for f in (poses.names if file_paths is None else file_paths)]
    if len(file_paths) != len(poses):
        raise ValueError(f"{len(file_paths)} file paths for {len(poses)} poses")
    if mask_paths is not None and len(mask_paths) != len(poses):
        raise ValueError(f"{len(mask_paths)} mask paths for {len(poses)} poses")
    if splits is not None:
        if sorted(splits) != sorted(NERFSTUDIO_SPLITS):
            raise ValueError(f"splits must be exactly {', '.join(NERFSTUDIO_SPLITS)}; got {', '.join(splits) or 'none'}")
        known = set(file_paths)
        for split, listed in splits.items():
            stray = [f for f in listed if str(f) not in known]
            if stray:
                raise ValueError(f"split {split} names {stray[0]!r}, which is no frame's file_path")
    shared = poses.shared_intrinsics
    pinhole = all(k.is_pinhole for k in poses.intrinsics)
    data: dict[str, Any] = {"camera_model": "PINHOLE" if pinhole else "OPENCV"}
    if shared is not None:
        data.update(_intrinsics_to_json(shared))
    s = poses.world_from_source
    data["applied_transform"], data["applied_scale"] = _applied_transform(s)
    data["rawnerf_world_from_source"] = {
        "scale": s.scale,
        "rotation": s.rotation.tolist(),
        "translation": s.translation.tolist(),
    }
    if splits is not None:
        for split in NERFSTUDIO_SPLITS:
            data[f"{split}_filenames"] = [str(f) for f in splits[split]]
    frames = []
    for i, (file_path, m) in enumerate(zip(file_paths, poses.world_from_cam)):
        frame: dict[str, Any] = {"file_path": file_path, "transform_matrix": m.tolist()}
        if mask_paths is not None:
            frame["mask_path"] = str(mask_paths[i])
        if shared is None:
            frame.update(_intrinsics_to_json(poses.intrinsics[i]))
        if poses.bounds is not None:
            frame["rawnerf_near_far"] = poses.bounds[i].tolist()
        frames.append(frame)
    data["frames"] = frames
    write_json(path, data)


# --- any of them ----------------------------------------------------------------------------------


def read_poses(path: PathLike, image_names: Sequence[str] | None = None) -> CameraPoses:
    """Reads poses from whatever ``path`` holds.

    - a COLMAP model folder, or a folder with ``sparse/0`` (or ``0``, ``sparse``);
    - a ``poses_bounds.npy`` file, or a folder with one (needs ``image_names``,
      one per row);
    - a ``transforms.json`` file, or a folder with one.

    A folder is searched in that order, so a RawNeRF reference scene (``raw/``,
    ``sparse/0``, ``poses_bounds.npy``) takes its poses from ``sparse/0``; when
    that model has no points, the bounds come from ``poses_bounds.npy`` if its rows
    match the model's images (sorted names).
    """
    path = Path(path)
    if path.is_dir():
        model_dir = find_colmap_model(path)
        if model_dir is not None:
            poses = read_colmap_model(model_dir)
            llff = path / "poses_bounds.npy"
            if poses.bounds is None and llff.is_file():
                array = np.load(llff, allow_pickle=False)
                if array.ndim == 2 and array.shape == (len(poses), 17):
                    poses = dataclasses.replace(poses, bounds=array[:, 15:17].astype(np.float64))
            return poses
        for name in ("poses_bounds.npy", "transforms.json"):
            if (path / name).is_file():
                return read_poses(path / name, image_names)
        raise RawnerfError(path, "no poses here (looked for sparse/0, poses_bounds.npy and transforms.json)")
    if not path.is_file():
        raise RawnerfError(path, "no such pose file")
    if path.suffix == ".npy":
        if image_names is None:
            raise RawnerfError(path, "poses_bounds.npy does not name its images: pass the image names (sorted)")
        return read_poses_bounds(path, image_names)
    if path.suffix == ".json":
        return read_transforms_json(path)
    raise RawnerfError(path, "unknown pose file (expected a COLMAP folder, poses_bounds.npy or transforms.json)")


def match_by_stem(poses: CameraPoses, names: Sequence[str]) -> tuple[CameraPoses, tuple[str, ...]]:
    """Pairs ``poses`` with ``names`` by file stem (no folder, no extension, case-insensitive).

    Returns the poses renamed to ``names`` (in ``names``' order, for those that
    match) and the names that no pose matches. Two poses with the same stem are
    ambiguous and raise a RawnerfError.
    """

    def stem(name: str) -> str:
        return Path(name.replace("\\", "/")).stem.lower()

    by_stem: dict[str, int] = {}
    for i, name in enumerate(poses.names):
        key = stem(name)
        if key in by_stem:
            raise RawnerfError(None, f"two posed images share the stem {key!r}: {poses.names[by_stem[key]]}, {name}")
        by_stem[key] = i
    matched = [n for n in names if stem(n) in by_stem]
    missing = tuple(n for n in names if stem(n) not in by_stem)
    rows = [by_stem[stem(n)] for n in matched]
    renamed = CameraPoses(
        names=tuple(matched),
        world_from_cam=poses.world_from_cam[rows],
        intrinsics=tuple(poses.intrinsics[r] for r in rows),
        points=poses.points,
        bounds=None if poses.bounds is None else poses.bounds[rows],
        world_from_source=poses.world_from_source,
    )
    return renamed, missing
