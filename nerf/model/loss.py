"""The training loss of one random batch of rays: sampling, rendering, the camera's
observation and every loss term the model's parts add.

Names and shapes:

- ``TrainData``: the training frames on the device. ``images`` (N, H, W, 3)
  float16 binned raw values; ``world_from_cam`` (N, 4, 4) float32 (OpenGL axes);
  ``relative_exposure`` (N,) float32; ``group`` (N,) int32 exposure group;
  optional ``masks`` (N, H, W) float16 and ``noise`` (N, 3, 2) float32.
- ``params``: ``{"field": ..., "calibration": (G, 3)}`` and one subtree per optional
  part the config switches on: ``"transient"`` (:mod:`.transient`), ``"appearance"``
  (:mod:`.appearance`), ``"pose"`` (:mod:`.poserefine`); the object-mask head
  (:mod:`.maskhead`) lives in ``params["field"]["mask"]`` and the proposal grid
  (:mod:`.proposal`) in ``params["field"]["proposal"]``, so every renderer of the
  field has them.
- Optional parts are ``None`` in :class:`.config.ModelConfig` when off: their
  parameters, loss terms and compute then do not exist (nothing is computed and
  masked out).
- A batch of ``rays_per_step`` rays is ``rays_per_step / K`` pixels, K the site
  rays of each pixel (:mod:`.sites`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .appearance import appearance_penalty, frame_gains
from .camera import expose
from .config import ModelConfig
from .field import total_variation
from .maskhead import mask_logits, mask_loss, surface_mask
from .poserefine import pose_penalty, refine_poses
from .rawloss import raw_loss, relative_residual
from .rays import pixel_rays
from .render import (
    SceneSpace,
    distortion_loss,
    far_end_share,
    proposal_penalty,
    render_rays,
)
from .sites import SiteLayout
from .transient import (
    composite_transient,
    masked_raw_loss,
    query_transient,
    transient_loss,
    uncertainty_floor,
)


class TrainData(NamedTuple):
    images: jnp.ndarray
    world_from_cam: jnp.ndarray
    relative_exposure: jnp.ndarray
    group: jnp.ndarray
    masks: jnp.ndarray | None = None  # (N, H, W) float16 object masks in [0, 1], when the dataset has them
    noise: jnp.ndarray | None = None  # (N, 3, 2) float32 NoiseProfile (S, O) per channel, when every raw has one

    @property
    def num_frames(self) -> int:
        return int(self.images.shape[0])


def sample_pixels(
    data: TrainData, key: jax.Array, n: int, sharding: jax.sharding.Sharding | None = None
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``n`` random training pixels: (n,) int32 frame index, row v and column u.

    ``sharding``: how to lay them out over devices (see :mod:`rawnerf.nerf.training.devices`); what is
    computed from them follows.
    """
    num, h, w = data.images.shape[:3]
    idx = jax.random.randint(key, (n,), 0, num * h * w)
    if sharding is not None:
        idx = jax.lax.with_sharding_constraint(idx, sharding)
    pix = idx % (h * w)
    return idx // (h * w), pix // w, pix % w


def pixel_rays_and_targets(
    data: TrainData,
    space: SceneSpace,
    frame: jnp.ndarray,
    v: jnp.ndarray,
    u: jnp.ndarray,
    sites: SiteLayout = SiteLayout(),
    pose_delta: jnp.ndarray | None = None,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Rays through (n,) pixels and their (n, 3) targets.

    ``sites``: one ray per site (:class:`SiteLayout`): origins and directions are
    (n * K, 3), pixel-major; the default is one ray through each pixel centre.
    ``pose_delta``: (N, 6) corrections of the frames' poses (:mod:`.poserefine`), or None.
    """
    target = data.images[frame, v, u].astype(jnp.float32)
    uf, vf = sites.site_coordinates(u.astype(jnp.float32), v.astype(jnp.float32))
    poses = data.world_from_cam[frame]
    if pose_delta is not None:
        poses = refine_poses(poses, pose_delta[frame])
    poses = jnp.repeat(poses, sites.count, axis=0)
    origins, directions = pixel_rays(space.intrinsics, poses, uf, vf)
    return origins, directions, target


def pixel_mask(head: dict[str, Any], out: dict[str, jnp.ndarray], k: int) -> jnp.ndarray:
    """(n,) object probability of each pixel: the mask head on ``render_rays``' output for
    n * K site rays (:func:`rawnerf.nerf.model.maskhead.surface_mask`), averaged over each pixel's K."""
    feats = out["features"]
    logits = mask_logits(head, feats.reshape(-1, feats.shape[-1])).reshape(out["weights"].shape)
    return jnp.mean(surface_mask(out["weights"], logits).reshape(-1, k), axis=1)


LossFn = Callable[[dict[str, Any], TrainData, jax.Array], tuple[jnp.ndarray, dict[str, jnp.ndarray]]]


def check_trainable(cfg: ModelConfig) -> None:
    """Raises ValueError for a config whose loss cannot be built."""
    if cfg.far_end_weight and cfg.render.far != "opaque":
        raise ValueError("far_end_weight prices the light on an opaque far end; with rays that may leave the scene there is none")


def make_loss_fn(
    cfg: ModelConfig, space: SceneSpace, reference_group: int, ray_sharding: jax.sharding.Sharding | None = None
) -> LossFn:
    """``loss_fn(params, data, key) -> (loss, metrics)``: the training loss of one random batch of rays."""
    check_trainable(cfg)

    def loss_fn(params: dict[str, Any], data: TrainData, key: jax.Array) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
        k_rays, k_samples, k_tv = jax.random.split(key, 3)
        sg = jax.lax.stop_gradient
        sites = cfg.sites
        pixels = max(1, cfg.rays_per_step // sites.count)
        frame, v, u = sample_pixels(data, k_rays, pixels, ray_sharding)
        pose_delta = params["pose"]["delta"] if cfg.poses is not None else None
        origins, directions, target = pixel_rays_and_targets(data, space, frame, v, u, sites, pose_delta)
        out = render_rays(params["field"], cfg.field, space, cfg.render, origins, directions, k_samples)
        site_frame = jnp.repeat(frame, sites.count)

        def predict(rgb: jnp.ndarray, p: dict[str, Any] = params, frames: jnp.ndarray = site_frame) -> jnp.ndarray:
            """(R * K, 3) radiance -> (R, 3) the binned raw values the camera would have measured.

            ``p``: the parameters holding the calibration (and appearance gains) to expose with;
            ``frames``: (R * K,) the frame of each site ray.
            """
            gain = None if cfg.appearance is None else frame_gains(p["appearance"], frames)
            exposed = expose(rgb, data.relative_exposure[frames], p["calibration"], data.group[frames], reference_group, cfg.white, gain)
            return sites.bin(exposed.reshape(-1, sites.count, 3))

        if cfg.transient is None:
            pred = predict(out["rgb"])
            data_loss = raw_loss(pred, target, cfg.loss)
        else:
            # The head learns on the joint render over a fixed static scene and fixed exposure
            # corrections; the static field and the corrections learn the raw loss on the static
            # render, without the pixels the head masks (see transient.py: "Who learns from what").
            d_t, c_t, beta = query_transient(params["transient"], cfg.transient, out["points"], out["features"], site_frame)
            both = composite_transient(sg(out["density"]), sg(out["radiance"]), d_t, c_t, beta, out["edges"], cfg.transient,
                                        out["render_edges"])
            joint = predict(both["rgb"], sg(params))
            noise = None if data.noise is None else data.noise[frame]
            floor = uncertainty_floor(joint, noise, sites.variance_weights(), cfg.transient)
            uncertainty = jnp.mean(both["uncertainty"].reshape(pixels, sites.count), axis=1)
            opacity = both["transient_opacity"]
            head_loss = transient_loss(relative_residual(joint, target), floor, uncertainty, d_t, opacity, cfg.transient)
            pred = predict(out["rgb"])
            pixel_opacity = jnp.mean(opacity.reshape(pixels, sites.count), axis=1)
            data_loss = head_loss + masked_raw_loss(pred, target, pixel_opacity, cfg.transient, cfg.loss)
        metrics: dict[str, jnp.ndarray] = {"mse": jnp.mean(jnp.square(pred - target))}
        if cfg.transient is not None:
            metrics["transient_opacity"] = jnp.mean(opacity)
        loss = data_loss
        if cfg.appearance is not None:
            loss = loss + appearance_penalty(params["appearance"], cfg.appearance)
        if cfg.poses is not None:
            loss = loss + pose_penalty(params["pose"], cfg.poses)
        if cfg.mask is not None:
            assert data.masks is not None, "a model with a mask head needs TrainData.masks"
            prob = pixel_mask(params["field"]["mask"], out, sites.count)
            loss = loss + cfg.mask.weight * mask_loss(prob, data.masks[frame, v, u])
        loss = loss + proposal_penalty(cfg.render, out)
        if cfg.distortion_weight:
            loss = loss + cfg.distortion_weight * distortion_loss(out["weights"], out["edges"])
        if cfg.far_end_weight:
            loss = loss + cfg.far_end_weight * far_end_share(out["weights"])
        if cfg.tv_weight:
            loss = loss + cfg.tv_weight * total_variation(params["field"], cfg.field, k_tv)
        metrics["data_loss"] = data_loss
        return loss, metrics

    return loss_fn
