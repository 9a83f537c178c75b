"""RawNeRF's weighted raw loss.

Names and shapes (R rays): ``prediction`` (R, 3) float32, the raw values the camera
would have recorded (:func:`rawnerf.nerf.model.camera.expose`: exposed, calibrated
and clipped at white); ``target`` (R, 3) float32 noisy binned raw values, 0 black,
1 white.

The loss is a weighted L2 whose weight follows the prediction (:class:`LossWeighting`):

    L = mean( w * (y_hat - y)^2 ),  w = (level + eps)^(p - 2) / (sg(y_hat) + eps)^p,

with ``level`` the mean target of the batch (read without gradient, at least 0).

With p = 2 this is RawNeRF's loss, ((y_hat - y) / (sg(y_hat) + eps))^2 with eps =
1e-3, the linearisation of an L2 loss on log(y + eps). Any p keeps the minimiser
at the *mean* of the noisy target (the weight is read without gradient), so the
noise averages out instead of biasing dark regions; the weight uses the clipped
prediction, never the noisy target. What p changes is which pixels the field's
limited capacity serves: p = 2 (a log tone curve) weighs a pixel at 0.5 of white
~600x less than one at 2 % of it, so the lamps, the window and the lit walls that
dominate linear PSNR are barely fitted; p = 1 is the weighting of the sRGB curve
(its slope squared falls as ~y^-1.17) and of shot noise (variance ~ y). The presets
use p = 1.5 (measured in :mod:`rawnerf.nerf.training.presets`).
``level`` only fixes the scale: a pixel at the batch's mean level weighs what
RawNeRF's loss gives it, so the regularisers' weights keep their meaning whatever
the scene's brightness (at p = 2 it drops out).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

RAW_LOSS_EPS = 1e-3


@dataclasses.dataclass(frozen=True)
class LossWeighting:
    """The raw loss's per-pixel weight (the module docstring): its power p and eps."""

    power: float = 2.0  # 2: RawNeRF's relative L2; 1: the sRGB curve's and shot noise's weighting
    eps: float = RAW_LOSS_EPS


RAWNERF_WEIGHTING = LossWeighting()


def relative_residual(prediction: jnp.ndarray, target: jnp.ndarray, eps: float = RAW_LOSS_EPS) -> jnp.ndarray:
    """(R, 3) (y_hat - y) / (sg(y_hat) + eps): the residual RawNeRF's loss squares."""
    # Times the reciprocal (not a division): the exact arithmetic raw_loss always had.
    return (prediction - target) * (1.0 / (jax.lax.stop_gradient(prediction) + eps))


def weighted_residual(prediction: jnp.ndarray, target: jnp.ndarray, weighting: LossWeighting = RAWNERF_WEIGHTING) -> jnp.ndarray:
    """(R, 3) sqrt(w) * (y_hat - y), the residual the raw loss squares (w: the module docstring)."""
    if weighting.power == 2.0:
        return relative_residual(prediction, target, weighting.eps)
    half = 0.5 * weighting.power
    # At least eps: a batch of dark frames' noise can average below black.
    level = jnp.maximum(jax.lax.stop_gradient(jnp.mean(target)), 0.0) + weighting.eps
    scale = jnp.power(level, half - 1.0) / jnp.power(jax.lax.stop_gradient(prediction) + weighting.eps, half)
    return (prediction - target) * scale


def raw_loss(prediction: jnp.ndarray, target: jnp.ndarray, weighting: LossWeighting = RAWNERF_WEIGHTING) -> jnp.ndarray:
    """The weighted L2 between (R, 3) clipped predictions and noisy targets: a scalar."""
    return jnp.mean(jnp.square(weighted_residual(prediction, target, weighting)))
