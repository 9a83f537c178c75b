"""The trainable scene: parameters, the train step and full-image rendering.

Names and shapes:

- ``TrainData``: the training frames on the device. ``images`` (N, H, W, 3)
  float16 binned raw values; ``world_from_cam`` (N, 4, 4) float32 (OpenGL axes);
  ``relative_exposure`` (N,) float32; ``group`` (N,) int32 exposure group.
- ``TrainState``: ``params`` (``{"field": ..., "calibration": (G, 3)}``), the
  optimiser state and the step counter. It is a pytree: checkpoints are its
  leaves.
- Randomness: one base key per run; step ``k`` uses ``fold_in(base, k)``, so a
  resumed run draws exactly the rays an uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .field import FieldConfig, init_field, total_variation
from .optim import OptimConfig, make_optimizer
from .rawloss import expose, raw_loss
from .rays import pixel_rays
from .render import RenderConfig, SceneSpace, distortion_loss, render_rays


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a training run's model and its optimisation."""

    field: FieldConfig = FieldConfig()
    render: RenderConfig = RenderConfig()
    optim: OptimConfig = OptimConfig()
    rays_per_step: int = 4096
    distortion_weight: float = 0.0  # mip-NeRF 360 distortion regulariser (0: off)
    tv_weight: float = 0.0  # total variation of the dense grid levels (0: off)


class TrainData(NamedTuple):
    images: jnp.ndarray
    world_from_cam: jnp.ndarray
    relative_exposure: jnp.ndarray
    group: jnp.ndarray


class TrainState(NamedTuple):
    params: dict[str, Any]
    opt_state: Any
    step: jnp.ndarray  # () int32


def init_state(key: jax.Array, cfg: ModelConfig, num_groups: int, radiance: np.ndarray | None = None) -> TrainState:
    """A fresh state; ``radiance`` (3,) is the typical scene radiance the field starts at."""
    params = {"field": init_field(key, cfg.field, radiance), "calibration": jnp.zeros((num_groups, 3), jnp.float32)}
    opt_state = make_optimizer(cfg.optim).init(params)
    return TrainState(params=params, opt_state=opt_state, step=jnp.zeros((), jnp.int32))


def mean_radiance(data: TrainData) -> np.ndarray:
    """(3,) mean training pixel over its frame's relative exposure: the field's starting radiance."""
    per_frame = np.asarray(jnp.mean(data.images.astype(jnp.float32), axis=(1, 2)))
    return np.mean(per_frame / np.asarray(data.relative_exposure)[:, None], axis=0)


def _all_finite(tree: Any) -> jnp.ndarray:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves))


def sample_training_rays(
    data: TrainData, space: SceneSpace, key: jax.Array, n: int, sharding: jax.sharding.Sharding | None = None
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``n`` random training pixels: frame index (n,), ray origins and directions (n, 3), targets (n, 3).

    ``sharding``: how to lay the rays out over devices (see :mod:`.devices`); what is
    computed from them follows.
    """
    num, h, w = data.images.shape[:3]
    idx = jax.random.randint(key, (n,), 0, num * h * w)
    if sharding is not None:
        idx = jax.lax.with_sharding_constraint(idx, sharding)
    frame = idx // (h * w)
    pix = idx % (h * w)
    v, u = pix // w, pix % w
    target = data.images[frame, v, u].astype(jnp.float32)
    origins, directions = pixel_rays(space.intrinsics, data.world_from_cam[frame], u.astype(jnp.float32), v.astype(jnp.float32))
    return frame, origins, directions, target


LossFn = Callable[[dict[str, Any], TrainData, jax.Array], tuple[jnp.ndarray, dict[str, jnp.ndarray]]]


def make_guarded_step(loss_fn: LossFn, optimizer: optax.GradientTransformation):
    """Jits ``step(state, data, base_key) -> (state, metrics)`` around a loss.

    Step k uses ``fold_in(base_key, k)``; a step whose loss or gradients are not
    finite is skipped (the state is kept, the counter advances) and reported in
    ``metrics["skipped"]``. ``loss_fn`` returns (loss, {"mse": ...}).
    """

    @jax.jit
    def step(state: TrainState, data: TrainData, base_key: jax.Array) -> tuple[TrainState, dict[str, jnp.ndarray]]:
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

    return step


def make_train_step(
    cfg: ModelConfig, space: SceneSpace, reference_group: int, ray_sharding: jax.sharding.Sharding | None = None
):
    """A jitted ``step(state, data, base_key) -> (state, metrics)`` (see :func:`make_guarded_step`).

    ``ray_sharding``: split each step's rays over devices (:func:`.devices.ray_sharding`);
    the state and data should then be replicated over the same mesh.
    """

    def loss_fn(params: dict[str, Any], data: TrainData, key: jax.Array) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
        k_rays, k_samples, k_tv = jax.random.split(key, 3)
        frame, origins, directions, target = sample_training_rays(data, space, k_rays, cfg.rays_per_step, ray_sharding)
        out = render_rays(params["field"], cfg.field, space, cfg.render, origins, directions, k_samples)
        pred = expose(out["rgb"], data.relative_exposure[frame], params["calibration"], data.group[frame], reference_group)
        data_loss = raw_loss(pred, target)
        loss = data_loss
        if cfg.distortion_weight:
            loss = loss + cfg.distortion_weight * distortion_loss(out["weights"], out["edges"])
        if cfg.tv_weight:
            loss = loss + cfg.tv_weight * total_variation(params["field"], cfg.field, k_tv)
        return loss, {"mse": jnp.mean(jnp.square(pred - target)), "data_loss": data_loss}

    return make_guarded_step(loss_fn, make_optimizer(cfg.optim))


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
    """
    intr = space.intrinsics

    @jax.jit
    def render_chunk(field_params: dict[str, Any], pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
        poses = jnp.broadcast_to(pose, (u.shape[0], 4, 4))
        o, d = pixel_rays(intr, poses, u, v)
        out = render_rays(field_params, cfg.field, space, cfg.render, o, d, None)
        return {k: out[k] for k in ("rgb", "acc", "depth", "median_depth", "first_depth")}

    def render(field_params: dict[str, Any], world_from_cam: np.ndarray) -> dict[str, np.ndarray]:
        return render_in_chunks(render_chunk, field_params, world_from_cam, intr, chunk)

    return render
