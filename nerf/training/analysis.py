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

Decided from a short probe (:mod:`rawnerf.nerf.training.probe`: a static model trained
for a few hundred steps renders the training views at 1/4 resolution, :class:`ProbeFit`),
where the user left them on "auto". Each is a test against what the sensor's noise and the
probe's own misfit give alone, estimated from the same frames, not a fixed share:

- **appearance** (:func:`appearance_evidence`): each frame's brightness the probe cannot
  explain is measured per channel in :data:`TILE`-pixel tiles (log of observed over
  rendered sums) and split by median polish into a per-frame effect and per-tile residuals;
  each exposure group's median is removed, and so is the part the frame shares with its
  :data:`NEIGHBOURS` nearest cameras: a short probe's misfit follows the camera's pose
  (neighbouring cameras see the same errors; on the forward-facing room a 200-step probe
  puts 1.5-3 % per frame on the row of cameras it sits in), while a flickering light or a
  varying shutter is the frame's own. The null is the spread the same estimate has from the
  residuals alone: the difference between the effects of two halves of each frame, in
  which a real per-frame gain cancels, or the sensor noise's share from the NoiseProfile
  where that is larger. On when the spread is :data:`rawnerf.nerf.model.appearance.APPEARANCE_RATIO`
  times the null and 1 % at least. A slow drift that follows the camera's path cannot be
  told from the misfit: ``--appearance on``.
- **transients** (:func:`transient_evidence`): outliers are pixels where the residual's local
  mean, signed and per channel (over :data:`SIGNED_BOX` pixels a side), is far beyond all
  frames' (median + :data:`OUTLIER_MADS` MAD: the noise and the misfit set the scale). An
  object only this frame shows leaves one colour of residual over its area, even where a short
  probe has half painted it into the field (as it does on a 360 orbit, whose cameras each see
  their own square from where no other camera looks); noise and blur change sign and cancel.
  A transient is a connected *region* of them, of
  :func:`rawnerf.nerf.model.transient.min_region_px` or more (18 pixels and 0.5 % of the
  frame), off the frame's :data:`RIM`, that the frame's pose neighbours
  do not share (misfit recurs where neighbouring cameras see the same thing). So an object in
  every frame, each its own, counts as much as one in a single frame, and a 1 % one as much
  as a 10 % one. What the probe paints all but exactly (a square of 10 % in every frame of the
  orbit, 4-10 % off) is not found: ``--transients on``.

Shapes: as :class:`ProbeFit` (N training frames at the probe's h x w).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import ndimage

from ..model.camera import decide_calibration, decide_saturation
from ..model.parts import Decision, Part

@dataclasses.dataclass(frozen=True)
class ProbeFit:
    """What the probe's static fit left: the training frames and its renders of them at 1/f resolution.

    Shapes (N training frames at h x w, the probe's resolution): ``images``, ``renders``
    (N, h, w, 3) float32 binned raw (white 1), the frames as f x f block means;
    ``saturated`` (N, h, w) bool, blocks with a saturated pixel; ``groups`` (N,) int
    exposure groups; ``noise_var`` (N, h, w, 3) float32 the variance the sensor's noise
    alone gives each block mean (its NoiseProfile at the rendered level, divided by the
    sites averaged), or None when the raws carry no NoiseProfile; ``world_from_cam`` (N, 4, 4)
    the frames' cameras (OpenGL convention, the scene's normalised world); ``steps`` the probe's steps.
    """

    images: np.ndarray
    renders: np.ndarray
    saturated: np.ndarray
    groups: np.ndarray
    noise_var: np.ndarray | None
    world_from_cam: np.ndarray
    steps: int


#: Probe pixels per side of the tiles whose brightness ratios the appearance test compares.
TILE = 8
#: Pose neighbours a frame's gain is compared with: the probe's misfit is smooth in the camera's
#: pose (neighbouring cameras see the same errors), a camera's own gain is not.
NEIGHBOURS = 3


@dataclasses.dataclass(frozen=True)
class AppearanceEvidence:
    """How much frames' brightness varies beyond the exposure, against what noise and misfit give alone.

    Each frame's gain is its log brightness (observed / rendered) the static probe cannot
    explain, per channel, each exposure group's median removed and the part shared with its
    :data:`NEIGHBOURS` nearest cameras taken off. ``spread``: the largest per-channel robust
    spread (1.4826 x MAD) of the gains over frames, natural log units (0.03 = 3 %).
    ``null``: the spread the same estimate has from noise and the probe's misfit alone, in
    the same channel: the robust spread of the difference of the gains two halves of each
    frame give, halved (a real gain is the same in both halves and cancels), times the
    neighbour subtraction's factor sqrt(1 + 1 / k); never less than the spread the sensor's
    noise alone gives (from the NoiseProfile and the pixels each tile sums, when there is one).
    """

    spread: float
    null: float

    @property
    def ratio(self) -> float:
        """``spread`` over ``null``: about 1 when nothing but noise and misfit moves the frames."""
        return self.spread / max(self.null, 1e-6)


def _robust_spread(x: np.ndarray, axis: int | None = None) -> np.ndarray:
    """1.4826 x the median absolute deviation (the standard deviation for Gaussian data), NaNs ignored."""
    med = np.nanmedian(x, axis=axis, keepdims=True)
    return 1.4826 * np.nanmedian(np.abs(x - med), axis=axis)


def _tile_log_ratios(fit: ProbeFit, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, ty, tx, 3) log(sum observed / sum rendered) per :data:`TILE` x TILE tile over the ``keep``
    (N, h, w) pixels, NaN where under half the tile is kept or either sum is not positive; and
    the variance the sensor's noise alone gives each (None without a NoiseProfile)."""
    n, h, w, _ = fit.images.shape
    ty, tx = max(h // TILE, 1), max(w // TILE, 1)
    t_h, t_w = h // ty, w // tx

    def tile_sums(x: np.ndarray) -> np.ndarray:
        return _block_sums(x, t_h, t_w).reshape(n, ty, tx, -1)

    k = keep[..., None].astype(np.float32)
    obs, ren, count = tile_sums(np.nan_to_num(fit.images) * k), tile_sums(fit.renders * k), tile_sums(k)
    ok = (count >= t_h * t_w / 2) & (obs > 0) & (ren > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(ok, np.log(obs / ren), np.nan)
        # The sensor noise's variance of each log ratio: var(sum observed) / (sum rendered)^2.
        noise = None if fit.noise_var is None else np.where(ok, tile_sums(fit.noise_var * k) / np.square(ren), np.nan)
    return ratios, noise


def _median_polish(table: np.ndarray, sweeps: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Tukey's median polish of an (N, B) table with NaNs: row effects (N,) and residuals (N, B)."""
    rows = np.zeros(table.shape[0])
    e = table.copy()
    for _ in range(sweeps):
        r = np.nan_to_num(np.nanmedian(e, axis=1)) if np.isfinite(e).any() else np.zeros(len(rows))
        rows += r
        e -= r[:, None]
        c = np.nanmedian(np.where(np.isfinite(e).any(axis=0), e, 0.0), axis=0)
        e -= np.nan_to_num(c)[None, :]
    return rows, e


def pose_neighbours(world_from_cam: np.ndarray, k: int) -> np.ndarray:
    """(N, k) each camera's ``k`` nearest others, by centre distance (in units of the cameras'
    median distance from their mean) plus the distance between viewing directions."""
    centres, forward = world_from_cam[:, :3, 3], -world_from_cam[:, :3, 2]
    scale = max(float(np.median(np.linalg.norm(centres - centres.mean(axis=0), axis=1))), 1e-9)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1) / scale + np.linalg.norm(forward[:, None] - forward[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1)[:, : min(k, len(d) - 1)]


def appearance_evidence(fit: ProbeFit) -> AppearanceEvidence:
    """The appearance test's statistic and its null (see :class:`AppearanceEvidence`), over the
    unsaturated, finite pixels; transients' tiles fall out of the medians on their own."""
    ratios, noise = _tile_log_ratios(fit, _valid(fit))
    n, ty, tx, _ = ratios.shape
    if n < 3:
        return AppearanceEvidence(0.0, 0.0)
    nb = pose_neighbours(np.asarray(fit.world_from_cam, np.float64), NEIGHBOURS)
    factor = np.sqrt(1.0 + 1.0 / nb.shape[1])
    spreads, nulls = np.zeros(3), np.zeros(3)
    for c in range(3):
        rows, e = _median_polish(ratios[..., c].reshape(n, -1))
        for g in np.unique(fit.groups):
            rows[fit.groups == g] -= np.median(rows[fit.groups == g])
        gains = rows - rows[nb].mean(axis=1)
        e = e.reshape(n, ty, tx)
        with np.errstate(all="ignore"):
            halves = [(e[:, :, : tx // 2], e[:, :, tx // 2 :]), (e[:, : ty // 2], e[:, ty // 2 :])]
            split = [np.nanmedian(a.reshape(n, -1), axis=1) - np.nanmedian(b.reshape(n, -1), axis=1) for a, b in halves]
        nulls[c] = max(float(np.nan_to_num(_robust_spread(d))) for d in split) / 2 * factor
        if noise is not None:
            # A median of B values has pi / 2 the variance of their mean.
            count = np.maximum(np.sum(np.isfinite(ratios[..., c]), axis=(1, 2)), 1)
            floor = float(np.sqrt(np.pi / 2 * np.nanmedian(np.nanmean(noise[..., c], axis=(1, 2)) / count))) * factor
            nulls[c] = max(nulls[c], floor)
        spreads[c] = float(np.nan_to_num(_robust_spread(gains)))
    c = int(np.argmax(spreads / np.maximum(nulls, 1e-6)))
    return AppearanceEvidence(float(spreads[c]), float(nulls[c]))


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


def _block_sums(images: np.ndarray, bh: int, bw: int) -> np.ndarray:
    """(N, H, W, ...) -> (N, H // bh, W // bw, ...) float32 sums of bh x bw blocks (the remainder cropped)."""
    n, h, w = images.shape[:3]
    h2, w2 = h // bh, w // bw
    x = images[:, : h2 * bh, : w2 * bw].astype(np.float32)
    return x.reshape(n, h2, bh, w2, bw, *images.shape[3:]).sum(axis=(2, 4))


def _box_mean(images: np.ndarray, factor: int) -> np.ndarray:
    """(N, H, W, ...) -> (N, H // f, W // f, ...) mean of f x f blocks."""
    return _block_sums(images, factor, factor) / np.float32(factor * factor)


def downscale_frames(images: np.ndarray, saturated: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Training frames at the probe's resolution: block means, and blocks with any saturated pixel."""
    return _box_mean(images, factor), _box_mean(saturated.astype(np.float32), factor) > 0


#: A pixel is an outlier when the local mean of its signed residual, relative to the local level,
#: exceeds median + OUTLIER_MADS x MAD of all frames' (robust: transients are a small share of all
#: pixels, so the median and MAD are what noise and the probe's misfit give).
OUTLIER_MADS = 12.0
#: Probe pixels per side of the box the signed residual is averaged over. An object the frame alone
#: shows leaves one colour of residual over its area, which the mean keeps; noise, and a short
#: probe's blur (too bright on one side of an edge, too dark on the other), change sign within it
#: and cancel. On the 360 orbit a 200-step probe paints each camera's own square into the field to
#: within 3-10 %, which only this mean still sees above the misfit (bench/decisions.py).
SIGNED_BOX = 7
#: Probe pixels along the frame's edge that are not tested: content there is seen by fewer
#: cameras, so the probe fits it worse (without the rim, the demo's dark room with SfM poses shows
#: a 20-px region on its right edge: a transient it does not have), and the box runs off the frame.
RIM = 2
#: A region of outliers is the probe's misfit, not a transient, when at least half of its frame's
#: pose neighbours have outliers over this share of its pixels: misfit recurs where neighbouring
#: cameras see the same thing, an object that is in one frame only does not.
SHARED = 0.5


@dataclasses.dataclass(frozen=True)
class TransientEvidence:
    """Outlier regions the static probe cannot explain, per training frame.

    ``region_px`` (N,) int: the area, in probe pixels, of each frame's largest connected
    region of outliers that its pose neighbours do not share; ``frame_px``: pixels in a probe frame. A frame has a transient
    when its region reaches :func:`rawnerf.nerf.model.transient.min_region_px`.
    """

    region_px: np.ndarray
    frame_px: int



def _valid(fit: ProbeFit) -> np.ndarray:
    """(N, h, w) bool: the pixels that say something (unsaturated, finite)."""
    return ~np.asarray(fit.saturated, bool) & np.all(np.isfinite(fit.images), axis=-1)


def outlier_map(fit: ProbeFit) -> np.ndarray:
    """(N, h, w) bool outliers (see :data:`OUTLIER_MADS`, :data:`SIGNED_BOX` and :data:`RIM`)."""
    images = np.asarray(fit.images, np.float32)
    renders = np.asarray(fit.renders, np.float32)
    valid = _valid(fit)
    h, w = valid.shape[1:]
    inner = np.zeros((h, w), bool)
    inner[RIM : h - RIM, RIM : w - RIM] = True
    valid &= inner
    if not valid.any():
        return valid
    weight = valid[..., None].astype(np.float32)
    box = (1, SIGNED_BOX, SIGNED_BOX)
    # (N, h, w, 3) mean signed residual over the box's valid pixels, and the mean level there.
    mean_residual = ndimage.uniform_filter((np.nan_to_num(images) - renders) * weight, size=box + (1,), mode="nearest")
    mean_residual /= np.maximum(ndimage.uniform_filter(weight, size=box + (1,), mode="nearest"), np.float32(1e-6))
    level = np.mean(renders, axis=-1)
    local_level = ndimage.uniform_filter(level, size=box, mode="nearest")
    # Relative to the level, floored in the shadows (where noise, not content, dominates it).
    floor = np.float32(max(float(np.percentile(level, 25)), 1e-6))
    stat = np.sqrt(np.mean(np.square(mean_residual), axis=-1)) / (local_level + floor)
    med = float(np.median(stat[valid]))
    mad = float(np.median(np.abs(stat[valid] - med))) * 1.4826
    return (stat > med + OUTLIER_MADS * max(mad, 1e-6)) & valid


def transient_evidence(fit: ProbeFit) -> TransientEvidence:
    """The transient test's statistic (see :class:`TransientEvidence`)."""
    outliers = outlier_map(fit)
    n = outliers.shape[0]
    nb = pose_neighbours(np.asarray(fit.world_from_cam, np.float64), NEIGHBOURS) if n > 1 else np.zeros((n, 0), int)
    near = ndimage.binary_dilation(outliers, structure=np.ones((1, 3, 3), bool))
    region = np.zeros(n, int)
    for i in range(n):
        labels, count = ndimage.label(outliers[i], structure=np.ones((3, 3)))
        if not count:
            continue
        areas = np.bincount(labels.ravel())[1:]
        for k in np.argsort(areas)[::-1]:
            pixels = labels == k + 1
            sharing = sum(float(np.mean(near[j][pixels])) >= SHARED for j in nb[i])
            if sharing < len(nb[i]) / 2 or not len(nb[i]):
                region[i] = int(areas[k])
                break
    frame_px = int(np.prod(outliers.shape[1:]))
    return TransientEvidence(region, frame_px)


