"""The views of a trained run: which cameras to render, and where they sit.

- Held-out and training views (:func:`view_list`), at the poses the field is
  registered to (:func:`view_poses`: corrected training cameras, held-out SfM
  cameras aligned to their own frames);
- camera paths (below), for a flythrough;
- :func:`renderer_for`: the run's full-image renderer.

What a render becomes (developed like a raw file) is :mod:`.export`'s.

Paths (``world_from_cam`` (N, 4, 4), OpenGL axes, in the dataset's normalised scene):

- forward-facing: a spiral around the mean camera, radii from the spread of the
  capture's cameras, looking at a focus depth (the harmonic mean of near and far);
- 360: an orbit at the cameras' mean distance and height, looking at the centre.
"""

from __future__ import annotations

import json
import time
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from ...dataset.format import Dataset, Frame
from ...poses.conventions import rotation_angle_deg
from ...rawio import RawnerfError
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


def view_list(run: TrainedRun, views: ViewSet, path_frames: int = 60) -> list[tuple[str, np.ndarray, Frame]]:
    """(name, world_from_cam (4, 4), reference frame) of each view to render."""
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
    if ds.manifest.rig == "360":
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
