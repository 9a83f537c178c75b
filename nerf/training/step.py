"""The jitted train step: a guarded optimiser update of the model's loss.

- ``TrainState``: ``params`` (see :mod:`rawnerf.nerf.model.loss`), the optimiser
  state and the step counter (() int32). It is a pytree: checkpoints are its leaves.
- Randomness: one base key per run; step ``k`` uses ``fold_in(base, k)``, so a
  resumed run draws exactly the rays an uninterrupted one would.
- A step whose loss or gradients are not finite is skipped: the state is kept, the
  counter advances, and ``metrics["skipped"]`` says so (the loop acts on it,
  :mod:`.health`).
- The model config is a static argument and the learning-rate :class:`.optim.Schedule`
  an input, so each model compiles once per process.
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

from ..model.appearance import init_appearance
from ..model.config import ModelConfig
from ..model.field import feature_width, init_field
from ..model.loss import LossFn, TrainData, check_trainable, make_loss_fn
from ..model.maskhead import init_mask_head
from ..model.poserefine import init_pose_refinement
from ..model.proposal import init_proposal
from ..model.render import SceneSpace
from ..model.transient import init_transient
from .health import all_finite
from .optim import Schedule, make_optimizer, schedule_of, without_schedule


class TrainState(NamedTuple):
    params: dict[str, Any]
    opt_state: Any
    step: jnp.ndarray  # () int32


#: ``step(state, data, base_key) -> (state, metrics)``: one jitted train step.
StepFn = Callable[[TrainState, TrainData, jax.Array], tuple[TrainState, dict[str, jnp.ndarray]]]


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


def guarded_update(
    loss_fn: LossFn, optimizer: optax.GradientTransformation, state: TrainState, data: TrainData, base_key: jax.Array
) -> tuple[TrainState, dict[str, jnp.ndarray]]:
    """One optimiser step on ``loss_fn`` (traceable; jitted by :func:`make_train_step`).

    Step k uses ``fold_in(base_key, k)``; a step whose loss or gradients are not
    finite is skipped (the state is kept, the counter advances) and reported in
    ``metrics["skipped"]``. ``loss_fn`` returns (loss, {"mse": ...}).
    """
    key = jax.random.fold_in(base_key, state.step)
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, data, key)
    ok = jnp.logical_and(jnp.isfinite(loss), all_finite(grads))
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
    """A jitted ``step(state, data, base_key) -> (state, metrics)``: :func:`guarded_update` of the model's loss.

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
