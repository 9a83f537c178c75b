"""The views of a trained run: which cameras to render, and where they sit.

- Held-out and training views (:func:`view_list`), at the poses the field is
  registered to (:func:`view_poses`: corrected training cameras, held-out SfM
  cameras aligned to their own frames);
- camera paths (below), for a flythrough, or read from a path file
  (:func:`read_camera_path`, written by ``rawnerf-view``'s recorder);
- :func:`renderer_for`: the run's full-image renderer.

What a render becomes (developed like a raw file) is :mod:`.export`'s.

Paths (``world_from_cam`` (N, 4, 4), OpenGL axes, in the dataset's normalised scene):

- forward-facing: a spiral around the mean camera, radii from the spread of the
  capture's cameras, looking at a focus depth (the harmonic mean of near and far);
- 360: an orbit at the cameras' mean distance and height, looking at the centre.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from ...dataset.format import Dataset, Frame
from ...poses.conventions import rotation_angle_deg
from ...rawio import RawnerfError
from ...rawio.atomic import write_json
from ..model.config import ModelConfig
from ..model.images import align_frames, make_image_renderer
from ..model.poserefine import AlignConfig, refine_poses
from ..model.render import SceneSpace
from ..training.rundir import TrainedRun
from ..training.analysis import SFM_POSE_SOURCES
from ..training.data import train_data

ViewSet = Literal["test", "train", "path"]


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, back, eye
    return m


def spiral_path(world_from_cam: np.ndarray, near_far: np.ndarray | None, n: int = 60, rotations: float = 2.0) -> np.ndarray:
    """(n, 4, 4) spiral around the mean of (N, 4, 4) forward-facing cameras."""
    centres = world_from_cam[:, :3, 3]
    mean_c = centres.mean(axis=0)
    back = world_from_cam[:, :3, 2].mean(axis=0)
    back /= np.linalg.norm(back)
    up = world_from_cam[:, :3, 1].mean(axis=0)
    if near_far is not None and len(near_far):
        near, far = float(np.min(near_far[:, 0])), float(np.max(near_far[:, 1]))
        focus = 1.0 / (0.25 / near + 0.75 / far)
    else:
        focus = 3.0
    target = mean_c - back * focus
    spread = np.percentile(np.abs(centres - mean_c), 90, axis=0)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    up_o = np.cross(back, right)
    out = []
    for theta in np.linspace(0.0, 2.0 * np.pi * rotations, n, endpoint=False):
        offset = right * spread[0] * np.cos(theta) + up_o * spread[1] * np.sin(theta) + back * 0.5 * spread[2] * np.sin(theta / 2)
        out.append(_look_at(mean_c + offset, target, up_o))
    return np.stack(out)


def orbit_path(world_from_cam: np.ndarray, n: int = 60) -> np.ndarray:
    """(n, 4, 4) orbit around the origin (the normalised 360 scene's centre), y up."""
    centres = world_from_cam[:, :3, 3]
    radius = float(np.mean(np.linalg.norm(centres[:, [0, 2]], axis=1)))
    height = float(np.mean(centres[:, 1]))
    out = []
    for theta in np.linspace(0.0, 2.0 * np.pi, n, endpoint=False):
        eye = np.array([radius * np.sin(theta), height, radius * np.cos(theta)])
        out.append(_look_at(eye, np.zeros(3), np.array([0.0, 1.0, 0.0])))
    return np.stack(out)


def view_list(
    run: TrainedRun, views: ViewSet, path_frames: int = 60, path_file: Path | None = None
) -> list[tuple[str, np.ndarray, Frame]]:
    """(name, world_from_cam (4, 4), reference frame) of each view to render.

    ``views == "path"``: the spiral or orbit of ``path_frames`` frames, or with
    ``path_file`` that file's keyframes interpolated to its frame count (else to
    ``path_frames``; :func:`read_camera_path`).
    """
    ds = run.dataset
    poses = ds.world_from_cam()
    frames = ds.frames
    if views in ("test", "train"):
        idx = ds.indices(views)
        if not idx:
            raise RawnerfError(ds.root, f"the dataset has no {views} views")
        # Frames render where the field sees them: corrected training cameras, aligned held-out
        # ones (as evaluation aligned them, when it did).
        at = _scored_poses(run, [frames[i].name for i in idx]) if views == "test" else None
        if at is None:
            at, _ = view_poses(run.model, run.space, run.params, ds, idx)
        return [(frames[i].name, at[k].astype(np.float64), frames[i]) for k, i in enumerate(idx)]
    train = ds.indices("train")
    ref = frames[train[0]]
    cams = poses[train].astype(np.float64)
    if path_file is not None:
        recorded = read_camera_path(path_file)
        path = interpolate_keyframes(recorded.keyframes, recorded.frames or path_frames)
    elif ds.manifest.rig == "360":
        path = orbit_path(cams, path_frames)
    else:
        nf = np.array([frames[i].near_far for i in train if frames[i].near_far], dtype=np.float64)
        path = spiral_path(cams, nf if nf.size else None, path_frames)
    return [(f"path_{k:04d}", p, ref) for k, p in enumerate(path)]


def _scored_poses(run: TrainedRun, names: list[str]) -> np.ndarray | None:
    """(K, 4, 4) the held-out poses the run's evaluation aligned (metrics.json), or None."""
    try:
        saved = json.loads(run.files.metrics.read_text())["held_out_poses"]["world_from_cam"]
        return np.asarray([saved[n] for n in names], np.float32)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def renderer_for(run: TrainedRun):
    """A full-image renderer of the trained scene at the dataset's resolution
    (:func:`rawnerf.nerf.model.images.make_image_renderer`)."""
    return make_image_renderer(run.model, run.space)


def view_poses(
    model: ModelConfig, space: SceneSpace, params: dict[str, Any], dataset: Dataset, indices: list[int]
) -> tuple[np.ndarray, str | None]:
    """(K, 4, 4) float32 poses to render the frames ``indices`` at, and a note on how they were found.

    - A training frame: as ingested, or at its corrected pose when the run refined
      its cameras (:mod:`rawnerf.nerf.model.poserefine`), since the field is registered to those.
    - A held-out frame: as ingested when the poses are exact or imported as such.
      When they are SfM estimates (:data:`rawnerf.nerf.training.analysis.SFM_POSE_SOURCES`), or the run
      refined its cameras, a held-out camera is off the field's frame by its own
      SfM error, a pixel or two, and a render there is misregistered against the
      view's image whatever the field: it is first aligned to its own noisy frame,
      the field fixed (:func:`rawnerf.nerf.model.images.align_frames`).
    """
    poses = dataset.world_from_cam()[indices]
    if not indices:
        return poses, None
    row = {i: k for k, i in enumerate(dataset.indices("train"))}
    out = poses.copy()
    trained = [k for k, i in enumerate(indices) if i in row]
    if trained and model.poses is not None:
        delta = np.asarray(jax.device_get(params["pose"]["delta"]))[[row[indices[k]] for k in trained]]
        out[trained] = np.asarray(refine_poses(jnp.asarray(poses[trained]), jnp.asarray(delta)))
    others = [k for k, i in enumerate(indices) if i not in row]
    estimated = dataset.manifest.pose_source in SFM_POSE_SOURCES
    if not others or not (estimated or model.poses is not None):
        return out, None
    t0 = time.perf_counter()
    align = AlignConfig()
    ref_group = dataset.manifest.exposure.reference_group
    data = train_data(dataset, [indices[k] for k in others])
    out[others] = align_frames(model, space, params, data, ref_group, jax.random.PRNGKey(0), align)
    turned, moved = _pose_change(poses[others], out[others])
    note = (f"{len(others)} held-out camera(s) aligned to their noisy frames ({align.steps} steps, "
            f"{time.perf_counter() - t0:.1f} s): turned {turned:.3f} degrees and moved {moved:.4f} units (medians)")  # fmt: skip
    return out, note


def _pose_change(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """Median rotation (degrees) and centre shift (world units) between two (K, 4, 4) pose sets."""
    angle = rotation_angle_deg(before[:, :3, :3], after[:, :3, :3])
    shift = np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=-1)
    return float(np.median(angle)), float(np.median(shift))


#: What a camera path file's "convention" must say: its poses are ours (see the module docstring).
PATH_CONVENTION = "opengl world_from_cam"
PATH_VERSION = 1


@dataclasses.dataclass(frozen=True, eq=False)
class CameraPath:
    """A camera path file's content (:func:`read_camera_path`).

    ``keyframes``: (K, 4, 4) float64 rigid world_from_cam, OpenGL axes, in the
    dataset's normalised scene; ``frames``: how many frames to interpolate them to
    (None: the reader's choice); ``fov_deg``: the vertical field of view the path was
    recorded with (for people and viewers; renders use the dataset's camera).
    """

    keyframes: np.ndarray
    frames: int | None = None
    fov_deg: float | None = None


def write_camera_path(path: Path, keyframes: np.ndarray, *, frames: int | None = None, fov_deg: float | None = None) -> None:
    """Writes a camera path file atomically: JSON ``{"version": 1, "convention":
    "opengl world_from_cam", "poses": [K 4x4 row-major lists], "frames": N, "fov_deg": F}``
    (``frames`` and ``fov_deg`` only when given). ``keyframes``: (K, 4, 4) rigid poses."""
    poses = np.asarray(keyframes, np.float64)
    _check_path_poses(poses, path)
    record: dict[str, Any] = {"version": PATH_VERSION, "convention": PATH_CONVENTION, "poses": poses.tolist()}
    if frames is not None:
        record["frames"] = int(frames)
    if fov_deg is not None:
        record["fov_deg"] = float(fov_deg)
    write_json(path, record)


def read_camera_path(path: Path) -> CameraPath:
    """A camera path file (:func:`write_camera_path`'s format).

    Raises:
        RawnerfError: one line naming the file: unreadable, not JSON, another version
            or convention, poses that are not a list of finite rigid 4x4 matrices, a
            frame count under 2 or a field of view outside (0, 180) degrees.
    """
    try:
        record = json.loads(Path(path).read_text())
    except OSError as exc:
        raise RawnerfError(path, f"unreadable camera path ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise RawnerfError(path, f"not a camera path file: not JSON ({exc})") from None
    if not isinstance(record, dict):
        raise RawnerfError(path, "not a camera path file: not a JSON object")
    if record.get("version") != PATH_VERSION:
        raise RawnerfError(path, f"camera path version {record.get('version')!r} is not {PATH_VERSION}")
    if record.get("convention") != PATH_CONVENTION:
        raise RawnerfError(path, f"camera path convention {record.get('convention')!r} is not {PATH_CONVENTION!r}")
    try:
        poses = np.asarray(record["poses"], np.float64)
    except KeyError:
        raise RawnerfError(path, "camera path has no 'poses'") from None
    except (TypeError, ValueError):
        raise RawnerfError(path, "camera path 'poses' is not a list of 4x4 number matrices") from None
    _check_path_poses(poses, path)
    frames = record.get("frames")
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int) or frames < 2):
        raise RawnerfError(path, f"camera path 'frames' {frames!r} must be a whole number of at least 2")
    fov = record.get("fov_deg")
    if fov is not None and (isinstance(fov, bool) or not isinstance(fov, (int, float)) or not 0.0 < fov < 180.0):
        raise RawnerfError(path, f"camera path 'fov_deg' {fov!r} must be a number of degrees in (0, 180)")
    return CameraPath(poses, frames, None if fov is None else float(fov))


def _check_path_poses(poses: np.ndarray, path: Path) -> None:
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise RawnerfError(path, f"camera path 'poses' must be a non-empty list of 4x4 matrices, got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise RawnerfError(path, "camera path 'poses' hold NaN or Inf")
    rot = poses[:, :3, :3]
    ortho = np.abs(np.einsum("kji,kjl->kil", rot, rot) - np.eye(3)).max(axis=(1, 2))
    bad = np.nonzero((ortho > 1e-4) | (np.linalg.det(rot) < 0.0) | (np.abs(poses[:, 3] - [0, 0, 0, 1]).max(axis=1) > 1e-9))[0]
    if bad.size:
        raise RawnerfError(path, f"camera path pose {int(bad[0])} is not a rigid transform (rotation and translation, last row 0 0 0 1)")


def interpolate_keyframes(keyframes: np.ndarray, frames: int) -> np.ndarray:
    """(frames, 4, 4) float64 poses through (K, 4, 4) keyframes: rotations slerped and
    centres linear between neighbours, the keyframes evenly spaced in time (``frames == K``
    gives the keyframes back). One keyframe gives ``frames`` copies of it."""
    from scipy.spatial.transform import Rotation, Slerp

    keys = np.asarray(keyframes, np.float64)
    if len(keys) == 1:
        return np.repeat(keys, frames, axis=0)
    t = np.linspace(0.0, len(keys) - 1.0, frames)
    index = np.arange(len(keys), dtype=np.float64)
    out = np.tile(np.eye(4), (frames, 1, 1))
    out[:, :3, :3] = Slerp(index, Rotation.from_matrix(keys[:, :3, :3]))(t).as_matrix()
    for axis in range(3):
        out[:, axis, 3] = np.interp(t, index, keys[:, axis, 3])
    # Exact keyframes where the time lands on one (slerp's round trip is only close).
    on_key = np.isclose(t, np.round(t))
    out[on_key] = keys[np.round(t[on_key]).astype(int)]
    return out
