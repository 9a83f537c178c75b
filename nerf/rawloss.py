"""The RawNeRF observation model and loss.

Names and shapes (R rays, G exposure groups):

- ``rgb``: (R, 3) float32 rendered linear radiance (camera RGB, unbounded).
- ``relative_exposure``: (R,) float32, the ray's frame exposure over the reference
  group's (shutter x ISO gain / f-number^2; see :mod:`rawnerf.dataset.exposure`).
- ``calibration``: (G, 3) float32 learned per-channel shutter corrections
  ``delta``; a frame of group g sees ``rgb * exposure * (1 + delta[g])``. They start
  at 0 and the reference group's row is held at 0 (otherwise the field's brightness
  and the corrections would trade off freely).
- ``target``: (R, 3) float32 noisy binned raw values, 0 black, 1 white.

The prediction is clipped at 1, where the sensor saturated, before the loss; the
loss is RawNeRF's weighted L2

    L = mean( ((y_hat - y) / (sg(y_hat) + eps))^2 ),  eps = 1e-3,

the linearisation of an L2 loss on log(y + eps): it weights dark pixels up (as a
tone curve would) while its minimiser stays the *mean* of the noisy target, so the
noise averages out instead of biasing dark regions. The weight uses the clipped
prediction, never the noisy target.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

RAW_LOSS_EPS = 1e-3


def expose(
    rgb: jnp.ndarray,
    relative_exposure: jnp.ndarray,
    calibration: jnp.ndarray,
    group: jnp.ndarray,
    reference_group: int,
    white: float | None = 1.0,
) -> jnp.ndarray:
    """Radiance -> expected raw values of each ray's frame, clipped at ``white`` (None: not clipped): (R, 3)."""
    is_reference = (jnp.arange(calibration.shape[0]) == reference_group)[:, None]
    delta = jnp.where(is_reference, 0.0, calibration)
    scale = relative_exposure[:, None] * (1.0 + jnp.take(delta, group, axis=0))
    exposed = rgb * scale
    return exposed if white is None else jnp.minimum(exposed, white)


def relative_residual(prediction: jnp.ndarray, target: jnp.ndarray, eps: float = RAW_LOSS_EPS) -> jnp.ndarray:
    """(R, 3) (y_hat - y) / (sg(y_hat) + eps): the residual RawNeRF's loss squares."""
    # Times the reciprocal (not a division): the exact arithmetic raw_loss always had.
    return (prediction - target) * (1.0 / (jax.lax.stop_gradient(prediction) + eps))


def raw_loss(prediction: jnp.ndarray, target: jnp.ndarray, eps: float = RAW_LOSS_EPS) -> jnp.ndarray:
    """RawNeRF's weighted L2 between (R, 3) clipped predictions and noisy targets: a scalar."""
    return jnp.mean(jnp.square(relative_residual(prediction, target, eps)))
