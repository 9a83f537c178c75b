"""Scene analysis: which optional parts of the model a dataset needs, and why.

"Model only what a scene requires": every optional part of :class:`ModelConfig`
is switched on here from evidence in the data (or because the user forced it), and
each decision carries a sentence saying what was seen. ``rawnerf-train`` prints
them and saves them in the run's ``config.json`` and ``metrics.json``.

Decided from the dataset alone (:func:`analyse_dataset`):

- **exposure calibration**: on when the training frames span more than one
  exposure group (with one group the reference group is the only one and its
  correction is fixed at 0: nothing to learn);
- **saturation**: on when training pixels saturated; predictions are then clipped
  at white before the loss, so a saturated pixel only says "at least white";
- **sensor sampling**: one ray per CFA site when the frames share a Bayer
  pattern (:func:`rawnerf.nerf.training.data.sensor_sites`);
- **parameterisation** and **model size** are reported from the manifest and the
  preset fit (:func:`rawnerf.nerf.training.presets.fit_to_images`);
- **pose refinement** (:func:`decide_pose_refinement`): only when asked for; it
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
  group's mean removed, above ``APPEARANCE_SPREAD`` (a robust spread: 1.4826 x the
  median absolute deviation).

Shapes: images, renders (N, h, w, 3) float32 binned raw at the probe's
resolution; saturated (N, h, w) bool; groups (N,) int.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import ndimage

from .config import Choice

#: A pixel is an outlier when its smoothed relative residual exceeds median + OUTLIER_MADS x MAD
#: of all frames' (robust: transients are a small share of all pixels).
OUTLIER_MADS = 10.0
#: A frame has localised outliers when they cover this share of it and mostly form one blob.
#: Measured with 200-step probes of 24-frame captures (bench/transients.py's scenes and the
#: other presets): frames with a transient bar had 5-25 % outliers; frames without had at
#: most 1.6 % (static room, orbit, dark room) and 3 % (the noisiest frames of hdr-bracket).
FRAME_OUTLIER_SHARE = 0.04
BLOB_SHARE = 0.4
#: Robust spread over frames (1.4826 x MAD, natural log units) of the unexplained brightness
#: that turns on per-image appearance gains: 0.04 = 4 %. Measured: 2-3 % on captures with no
#: per-frame change (a 200-step probe's own misfit), 5 % on hdr-bracket (+-5 % per frame).
APPEARANCE_SPREAD = 0.04


@dataclasses.dataclass(frozen=True)
class Decision:
    """One optional part: on or off, and what in the data decided it."""

    part: str
    on: bool
    reason: str

    def line(self) -> str:
        return f"{self.part}: {'on' if self.on else 'off'} ({self.reason})"

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
    if len(groups) > 1:
        exposures = [f.relative_exposure for f in frames]
        stops = np.log2(max(exposures) / min(exposures))
        calib = Decision("exposure calibration", True, f"{len(groups)} exposure groups over {stops:.1f} stops: "
                         "a per-channel shutter correction is learned for each but the reference")  # fmt: skip
    else:
        calib = Decision("exposure calibration", False, f"one exposure group ({dataclasses.asdict(settings[groups[0]])}): nothing to calibrate against")
    saturated = float(np.mean(np.asarray(dataset.saturated[list(indices)], dtype=np.float32)))
    if saturated > 0:
        sat = Decision("saturation", True, f"{100 * saturated:.3g} % of training pixels saturated: predictions clip at white before the loss")
    else:
        sat = Decision("saturation", False, "no training pixel saturated: predictions are not clipped")
    scene = dataset.manifest.scene
    kinds = {"ndc": "normalised device coordinates", "contract": "unbounded, contracted", "box": "a bounded box"}
    rig = dataset.manifest.rig
    param = Decision("parameterisation", True, f"{kinds.get(scene.parameterisation, scene.parameterisation)}: "
                     f"the ingest found a {rig} rig")  # fmt: skip
    return [calib, sat, param]


#: Pose sources that are SfM estimates (good to about a pixel): their held-out cameras are
#: aligned to their frames before scoring (:func:`rawnerf.nerf.outputs.views.view_poses`).
SFM_POSE_SOURCES = ("sfm", "colmap")


def decide_pose_refinement(choice: Choice) -> Decision:
    """Learned camera corrections (:mod:`.poserefine`): only when asked for.

    Measured on the demo capture (SfM poses, 0.74-0.77 px reprojection error, fast
    preset, 1500 steps, both runs scored at aligned held-out cameras): refining cost
    30 % of the step and gained +0.4 dB sRGB and -0.1 dB raw with the focal length
    solved, +0.3 dB in both with it held from the metadata, so at equal time it does
    not pay; "auto" leaves it off until a capture shows otherwise.
    """
    if choice == "on":
        return Decision("pose refinement", True, "--pose-refinement on: each training camera is corrected with the field")
    why = "--pose-refinement off" if choice == "off" else (
        "poses used as given (--pose-refinement on corrects each camera with the field: on the demo's SfM poses it "
        "cost 30 % of the step for at most +0.4 dB)")  # fmt: skip
    return Decision("pose refinement", False, why)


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


def decide_transients(stats: ResidualStats | None, names: Sequence[str], choice: Choice, probe_steps: int) -> Decision:
    """Transient head on or off (``choice`` "on"/"off" forces it; "auto" needs ``stats``)."""
    if choice != "auto":
        return Decision("transients", choice == "on", f"--transients {choice}")
    assert stats is not None
    flagged = np.flatnonzero(stats.localised())
    n = len(names)
    worst = int(np.argmax(stats.outlier_share))
    if flagged.size == 0:
        return Decision("transients", False, f"no frame has localised outliers after a {probe_steps}-step probe "
                        f"(most: {names[worst]}, {100 * stats.outlier_share[worst]:.2g} % of its pixels)")  # fmt: skip
    if flagged.size > n // 2:
        return Decision("transients", False, f"{flagged.size} of {n} frames have outliers after a {probe_steps}-step "
                        "probe: a misfit common to most frames, not objects that come and go")  # fmt: skip
    listed = ", ".join(f"{names[i]} {100 * stats.outlier_share[i]:.2g} %" for i in flagged[:4])
    more = ", ..." if flagged.size > 4 else ""
    return Decision("transients", True, f"{flagged.size} of {n} training frames have localised outliers the static "
                    f"scene cannot explain after a {probe_steps}-step probe ({listed}{more} of their pixels)")  # fmt: skip


def decide_appearance(stats: ResidualStats | None, choice: Choice, probe_steps: int) -> Decision:
    """Per-image appearance gains on or off (``choice`` forces; "auto" needs ``stats``)."""
    if choice != "auto":
        return Decision("appearance", choice == "on", f"--appearance {choice}")
    assert stats is not None
    spread = stats.appearance_spread()
    if spread > APPEARANCE_SPREAD:
        return Decision("appearance", True, f"frame brightness varies by {100 * spread:.3g} % (robust std over frames) beyond "
                        f"what the exposure explains, after a {probe_steps}-step probe: a colour gain is learned per image")  # fmt: skip
    return Decision("appearance", False, f"frame brightness varies by {100 * spread:.3g} % beyond the exposure "
                    f"(under {100 * APPEARANCE_SPREAD:g} %)")  # fmt: skip
