"""An object-mask head: one extra per-sample channel, composited along rays like colour.

Only a dataset ingested with ``--masks`` gets one; without masks the head does not
exist (no parameters, no loss term). Shapes and units for the whole module, with P
field samples, R rays of S samples each, and an image of H x W pixels:

- ``features``: (P, F) float32 per-sample features of the field (F = ``width``).
- ``params``: ``{"weight": (F,) float32, "bias": () float32}``, one linear layer.
- ``logits``: (P,) float32 (or (R, S) once reshaped), the log-odds that sample i
  lies on the object; ``sigmoid(logit)`` is its object probability m_i in [0, 1].
- ``weights``: (R, S) float32 volume-rendering weights w_i >= 0, summing to the
  ray's opacity ``acc`` <= 1 (:mod:`rawnerf.nerf.model.render`).
- ``probability``: (R,) float32, ``sum_i w_i m_i``: the probability that the
  surface the ray sees is the object. As every m_i <= 1 it is <= the ray's opacity:
  a ray that sees nothing (opacity 0) is never the object, and one through haze
  (opacity < 1) is at most as much object as it is surface.
- ``target``: (R,) float32 in [0, 1], the ingested mask of each ray's pixel (a 2x2
  mean where masks came at full resolution, so 0.25, 0.5, 0.75 occur at edges).
- IoU: ``probability`` (H, W) of a rendered view against ``truth`` (H, W) bool.

Everything is jax.numpy, float32, and runs under ``jax.jit`` on CPU or GPU as it is.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from .parts import Decision, Part

Params = dict[str, Any]


@dataclasses.dataclass(frozen=True)
class MaskConfig:
    """The object-mask head: its loss weight and the training masks' mean (its starting point)."""

    weight: float = 0.1  # binary cross-entropy, next to the raw loss
    mean_fraction: float = 0.5


#: Probabilities are squeezed into [MASK_EPS, 1 - MASK_EPS] inside the log of the loss
#: (and the initial bias is clipped there): log(1e-6) = -13.8 keeps the loss finite,
#: and 1 - 1e-6 is still distinct from 1 in float32 (whose spacing below 1 is 6e-8).
MASK_EPS = 1e-6


def init_mask_head(key: jax.Array, width: int, mean_fraction: float) -> Params:
    """A fresh head: zero weights and the bias logit(``mean_fraction``), float32.

    With zero weights every sample has probability ``mean_fraction`` (the capture's
    mean mask, e.g. the manifest's ``mask_mean_fraction``), so a ray of opacity
    ``acc`` starts at ``acc * mean_fraction`` instead of a coin toss; the gradient
    w.r.t. the weights (features x error) is nonzero from the first step. ``key`` is
    unused (nothing is random) and kept so every ``init_*`` takes one.
    """
    del key
    p = min(max(float(mean_fraction), MASK_EPS), 1.0 - MASK_EPS)
    bias = jnp.log(jnp.float32(p)) - jnp.log1p(jnp.float32(-p))
    return {"weight": jnp.zeros((width,), jnp.float32), "bias": bias.astype(jnp.float32)}


def mask_logits(params: Params, features: jnp.ndarray) -> jnp.ndarray:
    """(P, F) float32 features -> (P,) float32 object logits."""
    return features @ params["weight"] + params["bias"]


def composite_mask(weights: jnp.ndarray, logits: jnp.ndarray) -> jnp.ndarray:
    """(R,) float32 ``sum_i w_i sigmoid(logit_i)`` of (R, S) weights and logits: each ray's object probability."""
    return jnp.sum(weights * jax.nn.sigmoid(logits), axis=-1)


def surface_mask(weights: jnp.ndarray, logits: jnp.ndarray) -> jnp.ndarray:
    """(R,) float32: :func:`composite_mask` over the ray's opacity, the object probability of
    the surface the ray sees.

    The model renders this one: a field that is still partly translucent (dark
    surfaces drawn as transparency, opacity 0.27 on ``dark-room``, measured) caps the
    plain composite at its opacity, so it could never pass 0.5 there; divided by the
    opacity it is the mean of m_i under the ray's weights. Opacities under 1e-3 divide
    by 1e-3 instead, so a ray through empty space stays near 0.
    """
    acc = jnp.sum(weights, axis=-1)
    return composite_mask(weights, logits) / jnp.maximum(acc, jnp.float32(1e-3))


def mask_loss(probability: jnp.ndarray, target: jnp.ndarray) -> jnp.ndarray:
    """Mean binary cross-entropy of (R,) float32 ray probabilities against (R,) targets in [0, 1]; a float32 scalar.

    ``-(t log p + (1 - t) log(1 - p))``, with p first clipped to [0, 1] (rounding can
    lift a sum of weights just past 1) and then squeezed affinely to
    ``MASK_EPS + (1 - 2 MASK_EPS) p``: finite at p = 0 and 1, and unlike a hard clip
    at the ends a confidently wrong ray still gets a (finite) gradient.
    """
    eps = jnp.float32(MASK_EPS)
    target = jnp.asarray(target, jnp.float32)  # the dataset stores masks as float16
    p = jnp.clip(probability, 0.0, 1.0)
    inside = eps + (1 - 2 * eps) * p
    outside = eps + (1 - 2 * eps) * (1 - p)
    return -jnp.mean(target * jnp.log(inside) + (1 - target) * jnp.log(outside))


def mask_iou(probability: jnp.ndarray, truth: jnp.ndarray, threshold: float = 0.5) -> jnp.ndarray:
    """Intersection over union of ``probability >= threshold`` with ``truth``; a float32 scalar in [0, 1].

    Args:
        probability: (H, W) float32 rendered object probability.
        truth: (H, W) bool true object mask.

    Two empty masks agree perfectly: their IoU is 1 (the object is out of view and
    the head says so), not 0/0.
    """
    predicted = probability >= threshold
    intersection = jnp.sum(predicted & truth, dtype=jnp.float32)
    union = jnp.sum(predicted | truth, dtype=jnp.float32)
    return jnp.where(union > 0, intersection / jnp.maximum(union, 1.0), jnp.float32(1.0))


def decide_mask(mean_fraction: float | None) -> Decision:
    """The mask head: on exactly when the dataset has object masks (``mean_fraction``: the
    training masks' mean, the head's starting point; None: no masks)."""
    if mean_fraction is None:
        return Decision(Part.MASKS, False, "the dataset has no object masks (ingest --masks DIR adds them)")
    return Decision(Part.MASKS, True, f"the dataset has object masks ({100 * mean_fraction:.3g} % of training pixels): "
                    "a mask channel is trained and rendered", MaskConfig(mean_fraction=mean_fraction))  # fmt: skip
