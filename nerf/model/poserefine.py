"""Pose refinement: a learned rigid correction of each camera, for poses that SfM estimated.

SfM poses agree with their sparse points to their reprojection error, typically
0.3 to 1 pixel, and a forward-facing rig leaves the focal length and the rotations
weakly constrained (on the demo capture, 256 px wide at ISO 12800: 0.6 degrees of
rotation error, about 2 px, and a focal length 7 % long). A field trained on
misregistered views averages them: edges blur, textures double, and denoising by
many views stops below the noisy input. Learning a small correction of every
training camera from the photometric loss, together with the field, registers
the views to each other again (as nerfstudio's camera optimiser and BARF do).

Names and shapes (N cameras):

- ``params``: {"delta": (N, 6) float32}, zero-initialised; ``delta[:, :3]`` is a
  rotation vector (radians) and ``delta[:, 3:]`` a translation (world units), both
  in the camera's own frame (OpenGL axes, :mod:`.rays`);
- the corrected pose is ``world_from_cam @ cam_from_refined`` with
  ``cam_from_refined = [[R(delta[:3]), delta[3:]], [0, 1]]`` (:func:`refine_poses`):
  the camera turns about its own centre and moves along its own axes.
- Cost: the gradient to the poses runs back through the field along every ray,
  which the field's own gradient does not need: a step costs 30 % more (fast
  preset on 2 cores: 14.7k rays/s instead of 20.9k). A separate batch of 512 rays
  for the poses, with the field held, cost 18 % and left the poses to wander
  (each camera sees a few pixels a step): held-out raw PSNR fell 1 dB at 400 steps.
- Gauge: a common motion of every camera and the scene changes no image, so the
  corrections have a direction the data does not fix; a small L2 penalty
  (:func:`pose_penalty`) picks the smallest corrections there.

Held-out views were not trained on: their SfM poses keep their error, and a render
at such a pose is misregistered against the view's image by the same pixel or two,
which says nothing about the field. So evaluation first aligns each held-out camera
to its own *noisy* frame with the field fixed (:func:`align_poses`: 6 numbers per
view against tens of thousands of pixels, so the noise cannot be fitted), the
protocol of BARF and NeRF--, and then scores the render at the aligned pose
against the clean truth.

All functions are pure jax.numpy and run unchanged on CPU or GPU.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from .parts import Choice, Decision, Part

Params = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class PoseRefineConfig:
    """The correction's regulariser; its learning rate and start are :class:`.config.OptimConfig`'s
    ``pose_lr_scale`` and ``pose_delay``."""

    weight: float = 1e-3  # L2 on the corrections (rad^2 and world units^2): fixes the gauge


def init_pose_refinement(num_frames: int) -> Params:
    return {"delta": jnp.zeros((num_frames, 6), jnp.float32)}


def rotation_from_vector(omega: jnp.ndarray) -> jnp.ndarray:
    """(..., 3) rotation vectors (radians) -> (..., 3, 3) rotation matrices (Rodrigues).

    Near zero the series is used, so the value and its gradient stay finite at 0
    (where the corrections start).
    """
    theta_sq = jnp.sum(omega * omega, axis=-1)[..., None, None]
    small = theta_sq < 1e-8
    safe_sq = jnp.where(small, 1.0, theta_sq)
    theta = jnp.sqrt(safe_sq)
    a = jnp.where(small, 1.0 - theta_sq / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta_sq / 24.0, (1.0 - jnp.cos(theta)) / safe_sq)
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    zero = jnp.zeros_like(x)
    k = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], -2)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=omega.dtype), k.shape)
    return eye + a * k + b * (k @ k)


def refine_poses(world_from_cam: jnp.ndarray, delta: jnp.ndarray) -> jnp.ndarray:
    """(..., 4, 4) poses and (..., 6) corrections -> (..., 4, 4) corrected poses (module docstring)."""
    rot = rotation_from_vector(delta[..., :3])
    r = world_from_cam[..., :3, :3]
    new_rot = r @ rot
    new_centre = world_from_cam[..., :3, 3] + jnp.einsum("...ij,...j->...i", r, delta[..., 3:])
    top = jnp.concatenate([new_rot, new_centre[..., None]], axis=-1)
    return jnp.concatenate([top, world_from_cam[..., 3:, :]], axis=-2)


def pose_penalty(params: Params, cfg: PoseRefineConfig) -> jnp.ndarray:
    return cfg.weight * jnp.mean(jnp.square(params["delta"]))


@dataclasses.dataclass(frozen=True)
class AlignConfig:
    """Aligning held-out cameras to their frames (:func:`align_poses`)."""

    steps: int = 150
    rays: int = 4096  # a step's rays, over all the views aligned together
    lr_init: float = 2e-3  # Adam; radians and world units, as the corrections are
    lr_final: float = 1e-4


def align_poses(
    loss_fn: Callable[[jnp.ndarray, Any, jax.Array], jnp.ndarray],
    fixed: Any,
    num_views: int,
    key: jax.Array,
    cfg: AlignConfig = AlignConfig(),
) -> jnp.ndarray:
    """(num_views, 6) corrections that minimise ``loss_fn(delta, fixed, key)``, ``fixed`` held.

    ``loss_fn``: the raw loss of a random batch of the views' pixels (drawn with
    ``key``) rendered at the corrected poses; ``fixed``: the pytree it reads the
    field from (an argument of the jitted step, not a constant baked into it).
    Adam with an exponential decay from ``lr_init`` to ``lr_final``.
    """
    schedule = optax.exponential_decay(cfg.lr_init, cfg.steps, cfg.lr_final / cfg.lr_init)
    opt = optax.adam(schedule)

    @jax.jit
    def step(delta: jnp.ndarray, state: Any, fixed: Any, k: jnp.ndarray) -> tuple[jnp.ndarray, Any]:
        grad = jax.grad(loss_fn)(delta, fixed, jax.random.fold_in(key, k))
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)  # a bad batch leaves the poses where they are
        with jax.numpy_dtype_promotion("standard"):
            updates, state = opt.update(grad, state, delta)
        return optax.apply_updates(delta, updates), state

    delta = jnp.zeros((num_views, 6), jnp.float32)
    state = opt.init(delta)
    for k in range(cfg.steps):
        delta, state = step(delta, state, fixed, jnp.asarray(k, jnp.int32))
    return delta


def decide_pose_refinement(choice: Choice) -> Decision:
    """Learned camera corrections: only when asked for.

    Measured on the demo capture (SfM poses, 0.74-0.77 px reprojection error, fast
    preset, 1500 steps, both runs scored at aligned held-out cameras): refining cost
    30 % of the step and gained +0.4 dB sRGB and -0.1 dB raw with the focal length
    solved, +0.3 dB in both with it held from the metadata, so at equal time it does
    not pay; "auto" leaves it off until a capture shows otherwise.
    """
    if choice == "on":
        return Decision(Part.POSE_REFINEMENT, True, "--pose-refinement on: each training camera is corrected with the field",
                        PoseRefineConfig())  # fmt: skip
    why = "--pose-refinement off" if choice == "off" else (
        "poses used as given (--pose-refinement on corrects each camera with the field: on the demo's SfM poses it "
        "cost 30 % of the step for at most +0.4 dB)")  # fmt: skip
    return Decision(Part.POSE_REFINEMENT, False, why)
