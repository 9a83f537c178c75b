"""The optimiser: Adam with warm-up and log-linear decay, gradients clipped per parameter group.

Parameter groups (the top-level keys of the parameter pytree):

- ``field``: grid tables and MLP weights (and the object-mask head); the proposal
  grid inside it has a group of its own (``field_groups``);
- ``transient``: the transient head (:mod:`rawnerf.nerf.model.transient`), which starts after
  ``transient_delay`` of the run: the static field first explains what it can,
  so the head only masks what stays unexplained;
- ``calibration``: the (G, 3) per-group shutter corrections, and the per-image
  colour gains (``appearance``): both explain brightness the field should not;
- ``pose``: the training cameras' corrections (:mod:`rawnerf.nerf.model.poserefine`), at a small
  learning rate (radians and world units) after ``pose_delay`` of the run: early
  on the field is a blur whose gradients would only shake the cameras.

Each group has its gradients clipped by value and then by global norm on its own
(as RawNeRF does), so a burst of large field gradients cannot throw the
calibration off, and it has its own learning-rate multiplier and starts after a
delay (a fraction of the run) so the field fits first.

The numbers a run sets for itself (its length, its warm-up and its learning
rates, cut after a restore) form a :class:`Schedule` of arrays, which the jitted
train step takes as an input: a run stretched to a time budget, restored at a
lower rate or resumed reuses one compiled step instead of tracing a new one for
each number.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import optax

from ..model.config import OptimConfig


class Schedule(NamedTuple):
    """The schedule numbers of an :class:`OptimConfig`, as () float32 arrays (a pytree)."""

    lr_init: jnp.ndarray
    lr_final: jnp.ndarray
    warmup_steps: jnp.ndarray
    total_steps: jnp.ndarray


def schedule_of(cfg: OptimConfig) -> Schedule:
    """``cfg``'s schedule numbers as arrays."""
    return Schedule(*(jnp.asarray(float(getattr(cfg, f)), jnp.float32) for f in Schedule._fields))


def without_schedule(cfg: OptimConfig) -> OptimConfig:
    """``cfg`` with its schedule numbers zeroed: what stays fixed while the compiled step is reused."""
    return dataclasses.replace(cfg, **{f: 0 for f in Schedule._fields})


def log_linear_schedule(sched: Schedule, scale: float = 1.0, delay: jnp.ndarray | float = 0.0) -> optax.Schedule:
    """lr(t): 0 for ``delay`` steps, a linear warm-up, then log-linear from lr_init to lr_final."""

    def schedule(step: jnp.ndarray) -> jnp.ndarray:
        t = jnp.clip(step / jnp.maximum(sched.total_steps, 1.0), 0.0, 1.0)
        lr = jnp.exp(jnp.log(sched.lr_init) * (1.0 - t) + jnp.log(sched.lr_final) * t)
        warm = jnp.clip((step + 1.0 - delay) / jnp.maximum(sched.warmup_steps, 1.0), 0.0, 1.0)
        return scale * lr * warm

    return schedule


def make_optimizer(
    cfg: OptimConfig, field_groups: tuple[str, ...] = (), part_groups: tuple[str, ...] = (), sched: Schedule | None = None
) -> optax.GradientTransformation:
    """Adam per group with clipping; labels come from the top-level parameter keys.

    ``field_groups``: keys of ``params["field"]`` that get a group of their own, with
    the field's settings (the proposal grid: its gradients must not share the field's
    norm clip, or a large proposal gradient would shrink the field's step).
    ``part_groups``: optional top-level parts with settings of their own ("pose"); a
    group exists only when its part does, so the optimiser state (and a checkpoint of
    it) of a model without the part is what it was before the part existed.
    ``sched``: the schedule numbers (arrays, traced inside a jitted step); ``cfg``'s
    by default. The optimiser's state has the same structure for any schedule.
    """
    sched = schedule_of(cfg) if sched is None else sched

    def delay(fraction: float) -> jnp.ndarray:
        return jnp.floor(fraction * sched.total_steps)

    def group(scale: float, start: jnp.ndarray | float) -> optax.GradientTransformation:
        return optax.chain(
            optax.clip(cfg.clip_value),
            optax.clip_by_global_norm(cfg.clip_norm),
            optax.scale_by_adam(eps=cfg.adam_eps),
            optax.scale_by_learning_rate(log_linear_schedule(sched, scale, start)),
        )

    def labels(params: dict) -> dict:
        named = {"calibration": "calibration", "appearance": "calibration", "transient": "transient"}
        named.update({k: k for k in part_groups})
        out = {k: named.get(k, "field") for k in params}
        if field_groups and "field" in params:
            out["field"] = {k: (k if k in field_groups else "field") for k in params["field"]}
        return out

    return optax.multi_transform(
        {
            "field": group(1.0, 0),
            # The field must roughly fit before the corrections learn: early on every frame
            # is too dark and the corrections would run off to absorb it.
            "calibration": group(cfg.calibration_lr_scale, delay(cfg.calibration_delay)),
            "transient": group(1.0, delay(cfg.transient_delay)),
            **{name: group(1.0, 0) for name in field_groups},
            **({"pose": group(cfg.pose_lr_scale, delay(cfg.pose_delay))} if "pose" in part_groups else {}),
        },
        labels,
    )
