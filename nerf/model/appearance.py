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

from .parts import Choice, Decision, Part, forced

Params = dict[str, Any]


#: Appearance gains come on when the frames' unexplained brightness spreads this many times more
#: than noise and the probe's misfit make it spread alone
#: (:class:`rawnerf.nerf.training.analysis.AppearanceEvidence`) ...
APPEARANCE_RATIO = 2.5
#: ... and by at least this much (natural log units, 0.01 = 1 %): a smaller per-image change,
#: even if real, costs less than a part learned for it.
APPEARANCE_MIN_SPREAD = 0.01


@dataclasses.dataclass(frozen=True)
class AppearanceConfig:
    weight: float = 1e-2  # L2 on the log gains: prefer explaining a change by the scene


def init_appearance(num_frames: int) -> Params:
    return {"log_gain": jnp.zeros((num_frames, 3), jnp.float32)}


def gains(params: Params) -> jnp.ndarray:
    """(N, 3) per-image channel gains, their log mean over images 0."""
    g = params["log_gain"]
    return jnp.exp(g - jnp.mean(g, axis=0, keepdims=True))


def frame_gains(params: Params, frame: jnp.ndarray) -> jnp.ndarray:
    """(R, 3) the gain of each ray's image, ``frame`` (R,) int32 (:func:`rawnerf.nerf.model.camera.expose`'s ``gain``)."""
    return jnp.take(gains(params), frame, axis=0)


def appearance_penalty(params: Params, cfg: AppearanceConfig) -> jnp.ndarray:
    g = params["log_gain"]
    return cfg.weight * jnp.mean(jnp.square(g - jnp.mean(g, axis=0, keepdims=True)))


def decide_appearance(spread: float | None, null: float, choice: Choice, probe_steps: int) -> Decision:
    """Per-image gains on or off: ``choice`` forces; "auto" turns them on when the frames'
    brightness varies beyond the exposure and the camera's pose by :data:`APPEARANCE_RATIO`
    times what noise and the probe's misfit give alone, and by :data:`APPEARANCE_MIN_SPREAD`
    at least. ``spread``, ``null``: the robust spread over frames of their unexplained log
    brightness and the spread noise and misfit give it alone
    (:class:`rawnerf.nerf.training.analysis.AppearanceEvidence`, after a ``probe_steps``-step
    probe); ``spread`` None: no probe was run."""
    if (d := forced(Part.APPEARANCE, choice, "--appearance", AppearanceConfig())) is not None:
        return d
    if spread is None:
        return Decision(Part.APPEARANCE, False, "no probe (the run is too short for one)")
    ratio = spread / max(null, 1e-6)
    seen = (f"frame brightness varies by {100 * spread:.2g} % (robust std over frames) beyond the exposure, "
            f"{ratio:.2g}x the {100 * null:.2g} % noise and the {probe_steps}-step probe's misfit give alone")  # fmt: skip
    if ratio >= APPEARANCE_RATIO and spread >= APPEARANCE_MIN_SPREAD:
        return Decision(Part.APPEARANCE, True, f"{seen}: a colour gain is learned per image", AppearanceConfig())
    return Decision(Part.APPEARANCE, False, f"{seen} (on from {APPEARANCE_RATIO:g}x and {100 * APPEARANCE_MIN_SPREAD:g} %)")
