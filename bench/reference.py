"""The RawNeRF paper's model in this codebase: a big MLP with coarse-to-fine sampling, as a baseline.

This is the architecture and sampling of "NeRF in the Dark" (RawNeRF, CVPR 2022),
rebuilt on this package's rays, scene spaces, exposure model, loss and optimiser,
so that benchmarks compare *models* and nothing else. It is far too slow for a CPU
(tens of rays per second: an 8x256 MLP queried at every sample) and is not a
user-facing preset; ``bench/train.py`` trains it beside the ``fast`` preset.

The model, per ray:

- **Encoding**: plain NeRF positional encoding (not mip-NeRF's integrated one),
  ``gamma(x) = (x, sin(2^k x), cos(2^k x))`` for k = 0 .. L-1, with
  ``position_frequencies`` (10) octaves on the field-cube point and
  ``direction_frequencies`` (4) on the unit viewing direction: (3 + 6 L) channels.
  Points are those of the scene space (NDC or contracted, in [-1, 1]^3), so no
  cone footprint is available for an integrated encoding; plain encoding is what
  NeRF itself used with NDC.
- **MLP**: ``depth`` (8) ReLU layers of ``width`` (256), the position encoding
  concatenated again before layer ``skip_layer`` (4, 0-based: after four layers);
  a linear density head, softplus(x + ``density_shift``) (mip-NeRF's activation);
  a linear ``width`` bottleneck concatenated with the direction encoding, one ReLU
  layer of ``colour_width`` (128) and a linear RGB head with RawNeRF's
  ``exp(x - 5)`` activation (unbounded linear radiance).
- **Sampling**: ``coarse_samples`` stratified intervals over the span of the
  space's ray parameter that the fast renderer samples too, then ``fine_samples`` intervals drawn by inverse-CDF importance
  resampling of the coarse weights (mip-NeRF's resampling of interval *edges*,
  with its 2-tap max blur and ``resample_padding`` added to every weight). Two
  separate MLPs, one per pass, as in NeRF: with a plain (scale-unaware) encoding
  one MLP cannot serve both sample densities, which is why mip-NeRF could share
  one only with its integrated encoding. The paper used 128 + 128 samples
  (:data:`PAPER_REFERENCE`); the default here is 64 + 64, which halves the cost
  on a CPU.
- **Loss**: RawNeRF's weighted L2 (:func:`rawnerf.nerf.model.rawloss.raw_loss`) on the
  exposed, clipped prediction (:func:`rawnerf.nerf.model.camera.expose`) of *both* the
  coarse and the fine pass, the coarse term weighted by ``coarse_loss_weight``.
- **Optimiser**: :func:`rawnerf.nerf.training.optim.make_optimizer` with the reference's
  recipe: Adam, lr 1e-3 -> 1e-5 log-linear, warm-up, gradients clipped to 0.1 by
  value and global norm.

Names and shapes: R rays, Sc / Sf coarse / fine samples per ray.

- ``params``: ``{"coarse": mlp, "fine": mlp}``, each a dict of float32 arrays
  (``"trunk"``: a list of ``{"w", "b"}``, and ``"density"``, ``"bottleneck"``,
  ``"colour_hidden"``, ``"colour"``); in a :class:`~rawnerf.nerf.training.step.TrainState`
  it sits under ``params["field"]`` beside ``params["calibration"]`` (G, 3).
- ``edges``: (R, S + 1) float32 interval edges in the ray parameter u that
  :func:`rawnerf.nerf.model.render.composite` integrates over (NDC depth, between the
  scene's start and far; disparity-warped distance; or the near-far fraction; see
  :mod:`rawnerf.nerf.model.render`), spanning :func:`~rawnerf.nerf.model.render.parameter_range`.
- ``weights``: (R, S) float32 compositing weights, ``rgb`` (R, 3) float32 linear
  camera RGB, ``depth`` and ``acc`` (R,) float32 (camera depth, world units; opacity).

All functions are pure; randomness comes from explicit PRNG keys (``None``:
deterministic, for rendering).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rawnerf.nerf.model.camera import expose
from rawnerf.nerf.model.config import OptimConfig
from rawnerf.nerf.model.field import RADIANCE_SHIFT
from rawnerf.nerf.model.images import render_in_chunks
from rawnerf.nerf.model.loss import TrainData, pixel_rays_and_targets, sample_pixels
from rawnerf.nerf.model.proposal import resample_edges
from rawnerf.nerf.model.rawloss import raw_loss
from rawnerf.nerf.model.rays import pixel_rays
from rawnerf.nerf.model.render import SceneSpace, composite, ray_points, sample_edges
from rawnerf.nerf.training.optim import make_optimizer
from rawnerf.nerf.training.step import LossFn, TrainState, guarded_update

Params = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class ReferenceConfig:
    """The reference model and its optimisation (see the module docstring)."""

    position_frequencies: int = 10
    direction_frequencies: int = 4
    depth: int = 8
    width: int = 256
    skip_layer: int = 4
    colour_width: int = 128
    density_shift: float = -1.0
    coarse_samples: int = 64
    fine_samples: int = 64
    resample_padding: float = 0.01
    coarse_loss_weight: float = 1.0
    # The paper's 16384 rays a step take minutes each on a CPU; 1024 gives a baseline
    # that at least takes steps within a benchmark's budget.
    rays_per_step: int = 1024
    optim: OptimConfig = OptimConfig(
        lr_init=1e-3, lr_final=1e-5, warmup_steps=2500, total_steps=500_000, clip_value=0.1, clip_norm=0.1
    )


#: The paper's sampling and batch: 128 + 128 samples, 16384 rays a step, 500k steps.
PAPER_REFERENCE = ReferenceConfig(coarse_samples=128, fine_samples=128, rays_per_step=16384)


def reference_config(total_steps: int | None = None, base: ReferenceConfig = ReferenceConfig()) -> ReferenceConfig:
    """``base`` with its schedule stretched to ``total_steps`` (warm-up at most a tenth of it)."""
    if total_steps is None:
        return base
    warm = min(base.optim.warmup_steps, max(1, total_steps // 10))
    return dataclasses.replace(base, optim=dataclasses.replace(base.optim, total_steps=total_steps, warmup_steps=warm))


# --- encoding and MLP --------------------------------------------------------------------------


def positional_encoding(x: jnp.ndarray, frequencies: int) -> jnp.ndarray:
    """NeRF's encoding: (..., C) float32 -> (..., C (1 + 2 L)) float32, L = ``frequencies``.

    The output is ``[x, sin(2^0 x) .. sin(2^(L-1) x), cos(2^0 x) .. cos(2^(L-1) x)]``
    with each block of C channels ordered like ``x``.
    """
    scales = jnp.asarray(2.0 ** np.arange(frequencies), jnp.float32).reshape((1,) * (x.ndim - 1) + (frequencies, 1))
    scaled = (x[..., None, :] * scales).reshape(*x.shape[:-1], frequencies * x.shape[-1])
    return jnp.concatenate([x, jnp.sin(scaled), jnp.cos(scaled)], axis=-1)


def encoding_width(channels: int, frequencies: int) -> int:
    return channels * (1 + 2 * frequencies)


def _dense(key: jax.Array, fan_in: int, fan_out: int) -> Params:
    # He-uniform weights (for ReLU), zero bias: the initialisation mip-NeRF uses.
    limit = np.float32(np.sqrt(6.0 / fan_in))
    return {"w": jax.random.uniform(key, (fan_in, fan_out), jnp.float32, -limit, limit), "b": jnp.zeros((fan_out,), jnp.float32)}


def init_mlp(key: jax.Array, cfg: ReferenceConfig, radiance: np.ndarray | None = None) -> Params:
    """One pass's MLP (float32); the RGB bias starts at ``radiance`` (3,) linear camera RGB."""
    pos_width = encoding_width(3, cfg.position_frequencies)
    dir_width = encoding_width(3, cfg.direction_frequencies)
    keys = jax.random.split(key, cfg.depth + 4)
    trunk = []
    fan_in = pos_width
    for i in range(cfg.depth):
        if i == cfg.skip_layer:
            fan_in += pos_width
        trunk.append(_dense(keys[i], fan_in, cfg.width))
        fan_in = cfg.width
    colour = _dense(keys[cfg.depth + 3], cfg.colour_width, 3)
    start = np.full(3, np.exp(-RADIANCE_SHIFT)) if radiance is None else np.maximum(np.asarray(radiance, np.float64), 1e-6)
    colour["b"] = jnp.asarray(np.log(start) + RADIANCE_SHIFT, jnp.float32)
    return {
        "trunk": trunk,
        "density": _dense(keys[cfg.depth], cfg.width, 1),
        "bottleneck": _dense(keys[cfg.depth + 1], cfg.width, cfg.width),
        "colour_hidden": _dense(keys[cfg.depth + 2], cfg.width + dir_width, cfg.colour_width),
        "colour": colour,
    }


def _apply(layer: Params, x: jnp.ndarray) -> jnp.ndarray:
    return x @ layer["w"] + layer["b"][None, :]


def query_mlp(mlp: Params, cfg: ReferenceConfig, points: jnp.ndarray, view_dirs: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Density (P,) and linear radiance (P, 3) at (P, 3) cube points seen along (P, 3) unit directions."""
    enc = positional_encoding(points, cfg.position_frequencies)
    h = enc
    for i, layer in enumerate(mlp["trunk"]):
        if i == cfg.skip_layer:
            h = jnp.concatenate([h, enc], axis=-1)
        h = jax.nn.relu(_apply(layer, h))
    density = jax.nn.softplus(_apply(mlp["density"], h)[:, 0] + cfg.density_shift)
    feat = jnp.concatenate([_apply(mlp["bottleneck"], h), positional_encoding(view_dirs, cfg.direction_frequencies)], axis=-1)
    colour = _apply(mlp["colour"], jax.nn.relu(_apply(mlp["colour_hidden"], feat)))
    radiance = jnp.exp(jnp.minimum(colour - RADIANCE_SHIFT, 20.0))  # RawNeRF's exp(x - 5), overflow-safe
    return density, radiance


def init_reference(key: jax.Array, cfg: ReferenceConfig, num_groups: int, radiance: np.ndarray | None = None) -> TrainState:
    """A fresh :class:`TrainState`: both MLPs, zero calibration (G, 3), the optimiser state."""
    k_coarse, k_fine = jax.random.split(key)
    params = {
        "field": {"coarse": init_mlp(k_coarse, cfg, radiance), "fine": init_mlp(k_fine, cfg, radiance)},
        "calibration": jnp.zeros((num_groups, 3), jnp.float32),
    }
    opt_state = make_optimizer(cfg.optim).init(params)
    return TrainState(params=params, opt_state=opt_state, step=jnp.zeros((), jnp.int32))


# --- sampling ----------------------------------------------------------------------------------


def _render_pass(
    mlp: Params, cfg: ReferenceConfig, space: SceneSpace, origins: jnp.ndarray, directions: jnp.ndarray, view_dirs: jnp.ndarray, edges: jnp.ndarray
) -> dict[str, jnp.ndarray]:
    mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
    pts, depth = ray_points(space, origins, directions, mid)
    r, s, _ = pts.shape
    dirs = jnp.broadcast_to(view_dirs[:, None, :], (r, s, 3)).reshape(r * s, 3)
    density, radiance = query_mlp(mlp, cfg, pts.reshape(r * s, 3), dirs)
    out = composite(density.reshape(r, s), radiance.reshape(r, s, 3), edges, depth)
    out["edges"] = edges
    return out


def render_reference_rays(
    params: Params, cfg: ReferenceConfig, space: SceneSpace, origins: jnp.ndarray, directions: jnp.ndarray, key: jax.Array | None = None
) -> dict[str, dict[str, jnp.ndarray]]:
    """Coarse and fine renders of (R, 3) world rays: ``{"coarse": ..., "fine": ...}``.

    Each pass gives ``rgb`` (R, 3), ``acc``, ``depth``, ``median_depth`` (R,),
    ``weights`` (R, S) and ``edges`` (R, S + 1) (see :func:`rawnerf.nerf.model.render.composite`).
    ``key`` jitters both passes' samples (training); None is deterministic.
    """
    k_coarse, k_fine = (None, None) if key is None else jax.random.split(key)
    view_dirs = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
    coarse_edges = sample_edges(space, origins.shape[0], cfg.coarse_samples, k_coarse)
    coarse = _render_pass(params["coarse"], cfg, space, origins, directions, view_dirs, coarse_edges)
    fine_edges = resample_edges(k_fine, coarse_edges, coarse["weights"], cfg.fine_samples + 1, cfg.resample_padding)
    fine = _render_pass(params["fine"], cfg, space, origins, directions, view_dirs, fine_edges)
    return {"coarse": coarse, "fine": fine}


# --- training and rendering --------------------------------------------------------------------


def sample_training_rays(
    data: TrainData, space: SceneSpace, key: jax.Array, n: int
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``n`` random training pixels' rays through their centres: frame (n,), origins, directions, targets."""
    frame, v, u = sample_pixels(data, key, n)
    origins, directions, target = pixel_rays_and_targets(data, space, frame, v, u)
    return frame, origins, directions, target


def make_guarded_step(loss_fn: LossFn, optimizer: optax.GradientTransformation):
    """Jits ``step(state, data, base_key) -> (state, metrics)`` around any loss: the library's
    :func:`rawnerf.nerf.training.step.guarded_update` (non-finite steps skipped), for the baselines."""
    return jax.jit(functools.partial(guarded_update, loss_fn, optimizer))


def make_reference_step(cfg: ReferenceConfig, space: SceneSpace, reference_group: int):
    """A jitted ``step(state, data, base_key) -> (state, metrics)``, the contract of
    :func:`rawnerf.nerf.training.step.make_train_step` (the same guarded update,
    :func:`make_guarded_step`); ``metrics["mse"]`` is the fine pass's against the noisy target.
    """

    def loss_fn(params: Params, data: TrainData, key: jax.Array) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
        k_rays, k_samples = jax.random.split(key)
        frame, origins, directions, target = sample_training_rays(data, space, k_rays, cfg.rays_per_step)
        out = render_reference_rays(params["field"], cfg, space, origins, directions, k_samples)
        exposure, group = data.relative_exposure[frame], data.group[frame]
        pred_coarse = expose(out["coarse"]["rgb"], exposure, params["calibration"], group, reference_group)
        pred_fine = expose(out["fine"]["rgb"], exposure, params["calibration"], group, reference_group)
        loss = cfg.coarse_loss_weight * raw_loss(pred_coarse, target) + raw_loss(pred_fine, target)
        return loss, {"mse": jnp.mean(jnp.square(pred_fine - target))}

    return make_guarded_step(loss_fn, make_optimizer(cfg.optim))


def make_reference_renderer(cfg: ReferenceConfig, space: SceneSpace, chunk: int = 2048):
    """``render(field_params, world_from_cam (4, 4)) -> {"rgb": (H, W, 3), "depth", "acc": (H, W)}``.

    Float32 numpy arrays of the fine pass for every pixel of the space's intrinsics,
    rendered deterministically in fixed-size chunks (one compilation, the last
    chunk padded), like :func:`rawnerf.nerf.model.images.make_image_renderer`.
    """
    intr = space.intrinsics

    @jax.jit
    def render_chunk(field_params: Params, pose: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> dict[str, jnp.ndarray]:
        o, d = pixel_rays(intr, jnp.broadcast_to(pose, (u.shape[0], 4, 4)), u, v)
        fine = render_reference_rays(field_params, cfg, space, o, d, None)["fine"]
        return {k: fine[k] for k in ("rgb", "depth", "acc")}

    def render(field_params: Params, world_from_cam: np.ndarray) -> dict[str, np.ndarray]:
        return render_in_chunks(render_chunk, field_params, world_from_cam, intr, chunk)

    return render
