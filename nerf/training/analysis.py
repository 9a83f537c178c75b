"""Scene analysis: the evidence in the data behind each optional part of the model.

"Model only what a scene requires": every optional part of :class:`rawnerf.nerf.model.config.ModelConfig`
is switched on from evidence in the data (or because the user forced it), and
each decision carries a sentence saying what was seen. The decisions themselves
live with their parts (:mod:`rawnerf.nerf.model.parts` lists them); this module
measures what they decide on. ``rawnerf-train`` prints the decisions and saves
them in the run's ``config.json`` and ``metrics.json``.

Decided from the dataset alone (:func:`analyse_dataset`):

- **exposure calibration**: on when the training frames span more than one
  exposure group (with one group the reference group is the only one and its
  correction is fixed at 0: nothing to learn);
- **saturation**: on when training pixels saturated; predictions are then clipped
  at white before the loss, so a saturated pixel only says "at least white";
- **sensor sampling**: one ray per CFA site when the frames share a Bayer
  pattern (:func:`rawnerf.nerf.model.sites.decide_sites`);
- **parameterisation** and **model size** are reported from the manifest and the
  preset fit (:func:`rawnerf.nerf.training.presets.fit_to_images`);
- **pose refinement** (:func:`rawnerf.nerf.model.poserefine.decide_pose_refinement`): only when asked for; it
  has not paid for its cost on the captures measured (its docstring).

Decided from a short probe (:func:`residual_statistics` on renders of the training
views by a static model trained for a few hundred steps), where the user left
them on "auto":

- **transients**: on when some frames, but not most, have *localised* outliers:
  connected blobs of pixels the static model cannot explain. A blob in one frame is
  a transient; outliers in most frames at once are the probe's misfit (it is short),
  not a transient.
- **appearance**: on when frames' brightness differs, per channel, from the static
  model's by more than the metadata's exposure (and its per-group calibration)
  explains: the spread over frames of log(observed / rendered), each exposure
  group's mean removed (a robust spread: 1.4826 x the median absolute deviation),
  above :data:`rawnerf.nerf.model.appearance.APPEARANCE_SPREAD`.

Shapes: images, renders (N, h, w, 3) float32 binned raw at the probe's
resolution; saturated (N, h, w) bool; groups (N,) int.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import ndimage

from ..model.camera import decide_calibration, decide_saturation
from ..model.parts import Decision, Part

#: A pixel is an outlier when its smoothed relative residual exceeds median + OUTLIER_MADS x MAD
#: of all frames' (robust: transients are a small share of all pixels).
OUTLIER_MADS = 10.0
#: A frame has localised outliers when they cover this share of it and mostly form one blob.
#: Measured with 200-step probes of 24-frame captures (bench/transients.py's scenes and the
#: other presets): frames with a transient bar had 5-25 % outliers; frames without had at
#: most 1.6 % (static room, orbit, dark room) and 3 % (the noisiest frames of hdr-bracket).
FRAME_OUTLIER_SHARE = 0.04
BLOB_SHARE = 0.4


@dataclasses.dataclass(frozen=True)
class ResidualStats:
    """Per training frame: outlier share (N,), largest blob's share of them (N,), and
    the unexplained log brightness (N, 3) with each exposure group's mean removed."""

    outlier_share: np.ndarray
    blob_share: np.ndarray
    log_gain: np.ndarray

    def localised(self) -> np.ndarray:
        """(N,) bool: frames whose outliers are many enough and mostly one blob."""
        return (self.outlier_share >= FRAME_OUTLIER_SHARE) & (self.blob_share >= BLOB_SHARE)

    def appearance_spread(self) -> float:
        """Largest per-channel robust spread of ``log_gain`` over frames (a few transient frames
        do not move it)."""
        g = self.log_gain
        return float(np.max(1.4826 * np.median(np.abs(g - np.median(g, axis=0)), axis=0)))


def analyse_dataset(dataset: Any, indices: Sequence[int]) -> list[Decision]:
    """The decisions the dataset settles on its own (see the module docstring)."""
    frames = [dataset.frames[i] for i in indices]
    groups = sorted({f.exposure_group for f in frames})
    settings = dataset.manifest.exposure.groups
    calib = decide_calibration(groups, [f.relative_exposure for f in frames], dataclasses.asdict(settings[groups[0]]))
    sat = decide_saturation(float(np.mean(np.asarray(dataset.saturated[list(indices)], dtype=np.float32))))
    scene = dataset.manifest.scene
    kinds = {"ndc": "normalised device coordinates", "contract": "unbounded, contracted", "box": "a bounded box"}
    rig = dataset.manifest.rig
    param = Decision(Part.PARAMETERISATION, True, f"{kinds.get(scene.parameterisation, scene.parameterisation)}: "
                     f"the ingest found a {rig} rig")  # fmt: skip
    return [calib, sat, param]


#: Pose sources that are SfM estimates (good to about a pixel): their held-out cameras are
#: aligned to their frames before scoring (:func:`rawnerf.nerf.outputs.views.view_poses`).
SFM_POSE_SOURCES = ("sfm", "colmap")


def _box_mean(images: np.ndarray, factor: int) -> np.ndarray:
    """(N, H, W, ...) -> (N, H // f, W // f, ...) mean of f x f blocks."""
    n, h, w = images.shape[:3]
    h2, w2 = h // factor, w // factor
    x = images[:, : h2 * factor, : w2 * factor].astype(np.float32)
    x = x.reshape(n, h2, factor, w2, factor, *images.shape[3:])
    return x.mean(axis=(2, 4))


def downscale_frames(images: np.ndarray, saturated: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Training frames at the probe's resolution: block means, and blocks with any saturated pixel."""
    return _box_mean(images, factor), _box_mean(saturated.astype(np.float32), factor) > 0


def residual_statistics(images: np.ndarray, renders: np.ndarray, saturated: np.ndarray, groups: np.ndarray) -> ResidualStats:
    """What the static probe could not explain, per frame (see the module docstring)."""
    images = np.asarray(images, np.float32)
    renders = np.asarray(renders, np.float32)
    valid = ~np.asarray(saturated, bool) & np.all(np.isfinite(images), axis=-1)
    level = np.mean(renders, axis=-1)
    # Relative residual, floored in the shadows (where noise, not content, dominates it).
    floor = np.float32(max(float(np.percentile(level, 25)), 1e-6))
    rel = np.mean(np.abs(np.nan_to_num(images) - renders), axis=-1) / (level + floor)
    rel = np.where(valid, rel, 0.0)
    smooth = ndimage.uniform_filter(rel, size=(1, 3, 3), mode="nearest")
    med = float(np.median(smooth[valid]))
    mad = float(np.median(np.abs(smooth[valid] - med))) * 1.4826
    outliers = (smooth > med + OUTLIER_MADS * max(mad, 1e-6)) & valid
    n = images.shape[0]
    share, blob = np.zeros(n), np.zeros(n)
    for i in range(n):
        count = int(outliers[i].sum())
        share[i] = count / max(int(valid[i].sum()), 1)
        if count:
            labels, k = ndimage.label(outliers[i], structure=np.ones((3, 3)))
            blob[i] = np.max(np.bincount(labels.ravel())[1:]) / count
    log_gain = np.zeros((n, 3))
    keep = valid & ~outliers
    for i in range(n):
        obs = np.sum(np.where(keep[i][..., None], images[i], 0.0), axis=(0, 1))
        ren = np.sum(np.where(keep[i][..., None], renders[i], 0.0), axis=(0, 1))
        log_gain[i] = np.log(np.maximum(obs, 1e-12) / np.maximum(ren, 1e-12))
    for g in np.unique(groups):
        log_gain[groups == g] -= log_gain[groups == g].mean(axis=0)
    return ResidualStats(outlier_share=share, blob_share=blob, log_gain=log_gain)
