"""The trainable scene: parameters, the train step and full-image rendering.

Names and shapes:

- ``TrainData``: the training frames on the device. ``images`` (N, H, W, 3)
  float16 binned raw values; ``world_from_cam`` (N, 4, 4) float32 (OpenGL axes);
  ``relative_exposure`` (N,) float32; ``group`` (N,) int32 exposure group.
- ``TrainState``: ``params`` (``{"field": ..., "calibration": (G, 3)}`` and one
  subtree per optional part the config switches on: ``"transient"``
  (:mod:`.transient`), ``"appearance"`` (:mod:`.appearance`), ``"pose"``
  (:mod:`.poserefine`, the training cameras' corrections); the object-mask
  head, :mod:`.maskhead`, lives in ``params["field"]["mask"]`` and the proposal grid,
  :mod:`.proposal`, in ``params["field"]["proposal"]``, so every renderer of the
  field has them), the optimiser state and the step counter. It is a pytree: checkpoints are its leaves.
- Optional parts are ``None`` in :class:`ModelConfig` when off: their parameters,
  loss terms and compute then do not exist (nothing is computed and masked out).
- Randomness: one base key per run; step ``k`` uses ``fold_in(base, k)``, so a
  resumed run draws exactly the rays an uninterrupted one would.
- Sensor sampling (:class:`SiteLayout`): a binned pixel's R, G and B were measured
  at different sites of its 2x2 CFA tile, a quarter pixel from its centre. With a
  Bayer layout each pixel is rendered as K = 4 rays, one through each site; site k
  contributes its own channel (``weights`` (K, 3)), each clipped at white on its
  own as the sensor clipped it, so ``rays_per_step`` rays are rays_per_step / K
  pixels.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .appearance import AppearanceConfig, appearance_penalty, apply_appearance, init_appearance
from .field import FieldConfig, feature_width, init_field, total_variation
from .maskhead import init_mask_head, mask_logits, mask_loss, surface_mask
from .optim import OptimConfig, Schedule, make_optimizer, schedule_of, without_schedule
from .poserefine import AlignConfig, PoseRefineConfig, align_poses, init_pose_refinement, pose_penalty, refine_poses
from .proposal import init_proposal
from .rawloss import LossWeighting, expose, raw_loss, relative_residual
from .transient import (
    TransientConfig,
    composite_transient,
    init_transient,
    masked_raw_loss,
    query_transient,
    transient_loss,
    uncertainty_floor,
)
from .rays import pixel_rays
from .render import RenderConfig, SceneSpace, distortion_loss, far_end_share, proposal_penalty, render_rays


@dataclasses.dataclass(frozen=True)
class SiteLayout:
    """Where a binned pixel's channels were measured, relative to its centre.

    ``offsets``: (K, 2) (du, dv) in binned pixels from the pixel centre, one per site
    ray; ``weights``: (K, 3), binned channel c = sum_k weights[k, c] * site value k
    (each row selects the site's own channel; the two green sites get 1/2 each).
    The default is one ray through the centre for all three channels (images that
    were not binned from a mosaic).
    """

    offsets: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    weights: tuple[tuple[float, float, float], ...] = ((1.0, 1.0, 1.0),)
    label: str = "pixel centre"

    @staticmethod
    def from_cfa(pattern: str) -> SiteLayout:
        """The four sites of a binned 2x2 tile, ``pattern`` row-major ("RGGB", "GBRG", ...)."""
        if sorted(pattern) != sorted("RGGB"):
            raise ValueError(f"not a Bayer pattern: {pattern!r}")
        offsets, weights = [], []
        for k, letter in enumerate(pattern):
            dy, dx = divmod(k, 2)
            # Site (dy, dx) of the tile is centred a quarter binned pixel off the tile centre.
            offsets.append(((dx - 0.5) * 0.5, (dy - 0.5) * 0.5))
            channel = "RGB".index(letter)
            weights.append(tuple(float(c == channel) * (0.5 if letter == "G" else 1.0) for c in range(3)))
        return SiteLayout(tuple(offsets), tuple(weights), f"CFA sites ({pattern})")  # type: ignore[arg-type]

    @property
    def count(self) -> int:
        return len(self.offsets)

    def offsets_array(self) -> jnp.ndarray:
        return jnp.asarray(self.offsets, jnp.float32)  # (K, 2)

    def weights_array(self) -> jnp.ndarray:
        return jnp.asarray(self.weights, jnp.float32)  # (K, 3)

    def site_coordinates(self, u: jnp.ndarray, v: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """(n,) pixel columns and rows -> (n * K,) coordinates of their site rays, pixel-major."""
        offsets = self.offsets_array()
        return (u[:, None] + offsets[None, :, 0]).reshape(-1), (v[:, None] + offsets[None, :, 1]).reshape(-1)

    def variance_weights(self) -> jnp.ndarray:
        """(3,) the share of one site's noise variance a binned channel keeps: sum_k weights[k, c]^2."""
        return jnp.sum(jnp.square(self.weights_array()), axis=0)

    def bin(self, site_values: jnp.ndarray) -> jnp.ndarray:
        """(..., K, 3) per-site values -> (..., 3) binned values."""
        return jnp.einsum("...kc,kc->...c", site_values, self.weights_array())


@dataclasses.dataclass(frozen=True)
class MaskConfig:
    """The object-mask head: its loss weight and the training masks' mean (its starting point)."""

    weight: float = 0.1  # binary cross-entropy, next to the raw loss
    mean_fraction: float = 0.5


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a training run's model and its optimisation."""

    field: FieldConfig = FieldConfig()
    render: RenderConfig = RenderConfig()
    optim: OptimConfig = OptimConfig()
    rays_per_step: int = 4096
    distortion_weight: float = 0.0  # mip-NeRF 360 distortion regulariser (0: off)
    far_end_weight: float = 0.0  # price of the light the opaque far end holds (render.far_end_share; 0: free)
    tv_weight: float = 0.0  # total variation of the dense grid levels (0: off)
    sites: SiteLayout = SiteLayout()  # how a pixel's channels were sampled (from the dataset's CFA)
    white: float | None = 1.0  # predictions clip here before the loss, as saturated sites did (None: no clip)
    loss: LossWeighting = LossWeighting()  # which pixels the raw loss weighs up (rawloss.py)
    transient: TransientConfig | None = None  # NeRF-W transient head (None: none)
    appearance: AppearanceConfig | None = None  # per-image colour gains (None: none)
    mask: MaskConfig | None = None  # object-mask head, when the dataset has masks (None: none)
    poses: PoseRefineConfig | None = None  # a learned correction of each training camera (None: poses as given)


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


class TrainState(NamedTuple):
    params: dict[str, Any]
    opt_state: Any
    step: jnp.ndarray  # () int32


def optimiser_field_groups(cfg: ModelConfig) -> tuple[str, ...]:
    """The parts of ``params["field"]`` the optimiser clips on their own (:func:`.optim.make_optimizer`)."""
    return ("proposal",) if cfg.render.proposal is not None else ()


def make_model_optimizer(cfg: ModelConfig, sched: Schedule | None = None) -> optax.GradientTransformation:
    """:func:`.optim.make_optimizer` with the groups of the parts ``cfg`` has (``sched``: its schedule numbers)."""
    return make_optimizer(cfg.optim, optimiser_field_groups(cfg), ("pose",) if cfg.poses is not None else (), sched)


def init_state(
    key: jax.Array, cfg: ModelConfig, num_groups: int, radiance: np.ndarray | None = None, num_frames: int = 0
) -> TrainState:
    """A fresh state; ``radiance`` (3,) is the typical scene radiance the field starts at.

    ``num_frames``: the training images, for the per-image parts (transient, appearance).
    """
    # The field keeps the run's key, so a run without optional parts starts as it always did.
    params: dict[str, Any] = {"field": init_field(key, cfg.field, radiance), "calibration": jnp.zeros((num_groups, 3), jnp.float32)}
    if cfg.render.proposal is not None:
        params["field"]["proposal"] = init_proposal(cfg.render.proposal)
    k_transient = jax.random.fold_in(key, 1)
    if (cfg.transient is not None or cfg.appearance is not None or cfg.poses is not None) and num_frames < 1:
        raise ValueError("per-image parts (transient, appearance, pose refinement) need num_frames")
    if cfg.transient is not None:
        params["transient"] = init_transient(k_transient, cfg.transient, feature_width(cfg.field), num_frames)
    if cfg.appearance is not None:
        params["appearance"] = init_appearance(num_frames)
    if cfg.poses is not None:
        params["pose"] = init_pose_refinement(num_frames)
    if cfg.mask is not None:
        params["field"]["mask"] = init_mask_head(jax.random.fold_in(key, 2), feature_width(cfg.field), cfg.mask.mean_fraction)
    opt_state = make_model_optimizer(cfg).init(params)
    return TrainState(params=params, opt_state=opt_state, step=jnp.zeros((), jnp.int32))


def mean_radiance(data: TrainData) -> np.ndarray:
    """(3,) mean training pixel over its frame's relative exposure: the field's starting radiance."""
    per_frame = np.asarray(jnp.mean(data.images.astype(jnp.float32), axis=(1, 2)))
    return np.mean(per_frame / np.asarray(data.relative_exposure)[:, None], axis=0)


def _all_finite(tree: Any) -> jnp.ndarray:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves))


def sample_pixels(
    data: TrainData, key: jax.Array, n: int, sharding: jax.sharding.Sharding | None = None
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``n`` random training pixels: (n,) int32 frame index, row v and column u.

    ``sharding``: how to lay them out over devices (see :mod:`.devices`); what is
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


def sample_training_rays(
    data: TrainData,
    space: SceneSpace,
    key: jax.Array,
    n: int,
    sharding: jax.sharding.Sharding | None = None,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """:func:`sample_pixels` then :func:`pixel_rays_and_targets` (pixel centres): frame (n,), origins, directions, targets."""
    frame, v, u = sample_pixels(data, key, n, sharding)
    origins, directions, target = pixel_rays_and_targets(data, space, frame, v, u)
    return frame, origins, directions, target


def pixel_mask(head: dict[str, Any], out: dict[str, jnp.ndarray], k: int) -> jnp.ndarray:
    """(n,) object probability of each pixel: the mask head on ``render_rays``' output for
    n * K site rays (:func:`rawnerf.nerf.maskhead.surface_mask`), averaged over each pixel's K."""
    feats = out["features"]
    logits = mask_logits(head, feats.reshape(-1, feats.shape[-1])).reshape(out["weights"].shape)
    return jnp.mean(surface_mask(out["weights"], logits).reshape(-1, k), axis=1)


LossFn = Callable[[dict[str, Any], TrainData, jax.Array], tuple[jnp.ndarray, dict[str, jnp.ndarray]]]


def guarded_update(
    loss_fn: LossFn, optimizer: optax.GradientTransformation, state: TrainState, data: TrainData, base_key: jax.Array
) -> tuple[TrainState, dict[str, jnp.ndarray]]:
    """One optimiser step on ``loss_fn`` (traceable; see :func:`make_guarded_step`)."""
    key = jax.random.fold_in(base_key, state.step)
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, data, key)
    ok = jnp.logical_and(jnp.isfinite(loss), _all_finite(grads))
    # optax's Adam bias correction raises a float to an int32 count, which strict
    # promotion (on in our tests to catch our own mistakes) refuses.
    with jax.numpy_dtype_promotion("standard"):
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
    new_state = TrainState(
        params=jax.tree_util.tree_map(keep, params, state.params),
        opt_state=jax.tree_util.tree_map(keep, opt_state, state.opt_state),
        step=state.step + 1,
    )
    metrics = {"loss": loss, "mse": aux["mse"], "skipped": jnp.logical_not(ok)}
    return new_state, metrics


def make_guarded_step(loss_fn: LossFn, optimizer: optax.GradientTransformation):
    """Jits ``step(state, data, base_key) -> (state, metrics)`` around a loss.

    Step k uses ``fold_in(base_key, k)``; a step whose loss or gradients are not
    finite is skipped (the state is kept, the counter advances) and reported in
    ``metrics["skipped"]``. ``loss_fn`` returns (loss, {"mse": ...}).
    """
    return jax.jit(functools.partial(guarded_update, loss_fn, optimizer))


@functools.partial(jax.jit, static_argnames=("cfg", "space", "reference_group", "ray_sharding"))
def _model_step(
    state: TrainState,
    data: TrainData,
    base_key: jax.Array,
    sched: Schedule,
    *,
    cfg: ModelConfig,
    space: SceneSpace,
    reference_group: int,
    ray_sharding: jax.sharding.Sharding | None,
) -> tuple[TrainState, dict[str, jnp.ndarray]]:
    """:func:`guarded_update` of the model's loss and optimiser; ``cfg``'s schedule comes as ``sched``.

    The configs are static arguments, so jit's own cache compiles each model once per
    process, whoever builds its step (a `--minutes` run timing it, then running it; a restore; a resume).
    """
    loss_fn = make_loss_fn(cfg, space, reference_group, ray_sharding)
    return guarded_update(loss_fn, make_model_optimizer(cfg, sched), state, data, base_key)


def make_train_step(
    cfg: ModelConfig, space: SceneSpace, reference_group: int, ray_sharding: jax.sharding.Sharding | None = None
):
    """A jitted ``step(state, data, base_key) -> (state, metrics)`` (see :func:`make_guarded_step`).

    ``ray_sharding``: split each step's rays over devices (:func:`.devices.ray_sharding`);
    the state and data should then be replicated over the same mesh. Models that
    differ only in their schedule (length, warm-up, learning rates) share one
    compiled step.
    """
    check_trainable(cfg)
    fixed = dataclasses.replace(cfg, optim=without_schedule(cfg.optim))
    return functools.partial(
        _model_step, sched=schedule_of(cfg.optim), cfg=fixed, space=space, reference_group=reference_group, ray_sharding=ray_sharding
    )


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
            if cfg.appearance is not None:
                rgb = apply_appearance(p["appearance"], rgb, frames)
            exposed = expose(rgb, data.relative_exposure[frames], p["calibration"], data.group[frames], reference_group, cfg.white)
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


def align_frames(
    cfg: ModelConfig,
    space: SceneSpace,
    params: dict[str, Any],
    data: TrainData,
    reference_group: int,
    key: jax.Array,
    align: AlignConfig = AlignConfig(),
) -> np.ndarray:
    """(K, 4, 4) float32: the poses of ``data``'s K frames aligned to their images, the field fixed.

    For held-out views of a run that refined its cameras (:mod:`.poserefine`): the
    raw loss of the frames (noisy, as captured) at corrected poses is minimised over
    the 6 numbers of each frame's correction. The per-image parts (transients,
    appearance) belong to training frames and are left out.
    """
    plain = dataclasses.replace(cfg, transient=None, appearance=None, mask=None, poses=PoseRefineConfig(weight=0.0),
                                rays_per_step=align.rays, distortion_weight=0.0, far_end_weight=0.0, tv_weight=0.0)  # fmt: skip
    loss_fn = make_loss_fn(plain, space, reference_group)
    fixed = {"field": params["field"], "calibration": params["calibration"]}

    def loss_of_delta(delta: jnp.ndarray, fixed: dict[str, Any], key: jax.Array) -> jnp.ndarray:
        return loss_fn({**fixed, "pose": {"delta": delta}}, data, key)[0]

    delta = align_poses(loss_of_delta, fixed, data.num_frames, key, align)
    return np.asarray(refine_poses(data.world_from_cam, delta))


ChunkRenderer = Callable[[Any, jnp.ndarray, jnp.ndarray, jnp.ndarray], dict[str, jnp.ndarray]]


def render_in_chunks(
    render_chunk: ChunkRenderer, field_params: Any, world_from_cam: np.ndarray, intr: Any, chunk: int
) -> dict[str, np.ndarray]:
    """Every pixel of an ``intr``-sized image through a jitted ``render_chunk(params, pose, u, v)``.

    Fixed-size chunks (the last padded) keep one compilation; outputs are numpy
    (H, W, ...) arrays of each key ``render_chunk`` returns.
    """
    h, w = intr.height, intr.width
    vv, uu = np.meshgrid(np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32), indexing="ij")
    n = h * w
    pad = (-n) % chunk
    u = np.concatenate([uu.ravel(), np.zeros(pad, np.float32)])
    v = np.concatenate([vv.ravel(), np.zeros(pad, np.float32)])
    pose = jnp.asarray(world_from_cam, jnp.float32)
    parts: dict[str, list[np.ndarray]] = {}
    for s in range(0, u.size, chunk):
        out = render_chunk(field_params, pose, jnp.asarray(u[s : s + chunk]), jnp.asarray(v[s : s + chunk]))
        for k, val in out.items():
            parts.setdefault(k, []).append(np.asarray(val))
    return {k: np.concatenate(c)[:n].reshape(h, w, *c[0].shape[1:]) for k, c in parts.items()}


def make_image_renderer(cfg: ModelConfig, space: SceneSpace, chunk: int = 8192):
    """``render(field_params, world_from_cam (4, 4)) -> dict of (H, W, ...) numpy arrays``.

    Renders all pixels of the space's intrinsics in fixed-size chunks (one jit
    compilation, the last chunk padded), deterministically (no sample jitter).
    ``rgb`` (H, W, 3) is the binned radiance of ``cfg.sites``; with several sites
    ``site_rgb`` (H, W, K, 3) holds each site ray's radiance (for clipping each site
    at white, :func:`rawnerf.nerf.report.exposed_render`); with a mask head ``mask``
    (H, W) is the probability that each pixel sees the object.
    """
    intr = space.intrinsics

    sites = cfg.sites

    @jax.jit
    def render_chunk(field_params: dict[str, Any], pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
        n, k = u.shape[0], sites.count
        uu, vv = sites.site_coordinates(u, v)
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (n * k, 4, 4)), uu, vv)
        out = render_rays(field_params, cfg.field, space, cfg.render, o, d, None)
        site_rgb = out["rgb"].reshape(n, k, 3)
        # Depth and opacity are means over the site rays (a quarter pixel apart).
        result = {key: jnp.mean(out[key].reshape(n, k), axis=1) for key in ("acc", "scene_acc", "depth", "median_depth", "first_depth")}
        result["rgb"] = sites.bin(site_rgb)
        if k > 1:
            result["site_rgb"] = site_rgb
        if cfg.mask is not None:
            result["mask"] = pixel_mask(field_params["mask"], out, k)
        return result

    def render(field_params: dict[str, Any], world_from_cam: np.ndarray) -> dict[str, np.ndarray]:
        return render_in_chunks(render_chunk, field_params, world_from_cam, intr, chunk)

    return render


def make_transient_renderer(cfg: ModelConfig, space: SceneSpace, chunk: int = 8192):
    """``render(params, world_from_cam (4, 4), frame) -> dict of (H, W, ...) numpy arrays`` for a training image.

    With the transient head of training image ``frame`` (its index among the training
    frames): ``transient_opacity`` (H, W), the transient mask A_t in [0, 1], and
    ``rgb`` (H, W, 3), static and transient radiance composited (what the image
    showed). Rays through the pixel centres; needs ``cfg.transient``.
    """
    if cfg.transient is None:
        raise ValueError("the model has no transient head")
    tcfg = cfg.transient
    intr = space.intrinsics

    @jax.jit
    def render_chunk(params: dict[str, Any], pose_frame: tuple[jnp.ndarray, jnp.ndarray], u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
        pose, frame = pose_frame
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (u.shape[0], 4, 4)), u, v)
        out = render_rays(params["field"], cfg.field, space, cfg.render, o, d, None)
        frames = jnp.broadcast_to(frame, (u.shape[0],))
        d_t, c_t, beta = query_transient(params["transient"], tcfg, out["points"], out["features"], frames)
        both = composite_transient(out["density"], out["radiance"], d_t, c_t, beta, out["edges"], tcfg, out["render_edges"])
        return {"rgb": both["rgb"], "transient_opacity": both["transient_opacity"]}

    def render(params: dict[str, Any], world_from_cam: np.ndarray, frame: int) -> dict[str, np.ndarray]:
        def chunk_fn(p: Any, pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
            return render_chunk(p, (pose, jnp.asarray(frame, jnp.int32)), u, v)

        return render_in_chunks(chunk_fn, params, world_from_cam, intr, chunk)

    return render
