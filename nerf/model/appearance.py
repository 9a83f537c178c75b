"""Per-image appearance: a learned colour gain for each training image.

The exposure model explains brightness changes the metadata records (shutter,
ISO, aperture) and, per exposure group, a learned shutter calibration. What is left
(flickering lights, a lamp switched on, auto white balance drifting, a shutter
whose real time varies shot to shot) shows as a per-image colour scale. NeRF-W
models this with an appearance embedding fed into the colour MLP; for linear raw
data, where such changes are multiplicative and global, the embedding reduces to a
per-image, per-channel log gain, which is what this module learns.

Names and shapes (N training images, R rays):

- ``params``: {"log_gain": (N, 3) float32}, zero-initialised;
- ``gains(params)``: (N, 3) float32 multipliers, exp of the log gains *centred over
  the images* (their mean is fixed at 0), so the field keeps the average appearance
  and the gains cannot drift together with the field's brightness. Novel views are
  rendered with the average appearance (gain 1).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

Params = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class AppearanceConfig:
    weight: float = 1e-2  # L2 on the log gains: prefer explaining a change by the scene


def init_appearance(num_frames: int) -> Params:
    return {"log_gain": jnp.zeros((num_frames, 3), jnp.float32)}


def gains(params: Params) -> jnp.ndarray:
    """(N, 3) per-image channel gains, their log mean over images 0."""
    g = params["log_gain"]
    return jnp.exp(g - jnp.mean(g, axis=0, keepdims=True))


def apply_appearance(params: Params, rgb: jnp.ndarray, frame: jnp.ndarray) -> jnp.ndarray:
    """(R, 3) radiance seen by (R,) images -> with each image's gain."""
    return rgb * jnp.take(gains(params), frame, axis=0)


def appearance_penalty(params: Params, cfg: AppearanceConfig) -> jnp.ndarray:
    g = params["log_gain"]
    return cfg.weight * jnp.mean(jnp.square(g - jnp.mean(g, axis=0, keepdims=True)))
