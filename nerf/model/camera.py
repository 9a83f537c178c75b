"""The camera's observation of the scene: radiance -> the raw values a frame recorded.

One function (:func:`expose`) serves training (JAX, under ``jit``) and evaluation
(numpy), picked by the type of its input as :func:`rawnerf.isp.stages.array_namespace`
does, so what is scored is what was fitted. Per channel c of a ray seen by frame i
of exposure group g::

    raw_c = min(white, rgb_c * gain_ic * relative_exposure_i * (1 + delta_gc))

Names and shapes (``...`` is (R,) rays in training, () for a whole image):

- ``rgb``: (..., 3) float32 linear radiance (camera RGB, unbounded), or (H, W, 3) /
  (H, W, K, 3) per-site images with a scalar frame;
- ``relative_exposure``: (...) float32, the frame's exposure over the reference
  group's (shutter x ISO gain / f-number^2; :mod:`rawnerf.dataset.exposure`);
- ``calibration``: (G, 3) float32 learned per-channel shutter corrections ``delta``
  (the **exposure calibration** part): they start at 0 and the reference group's row
  is held at 0, otherwise the field's brightness and the corrections would trade off
  freely;
- ``group``: (...) int32 exposure group of each ray's frame;
- ``gain``: (..., 3) float32 per-image colour gains (the **appearance** part,
  :mod:`.appearance`), or None: they belong to training frames, so held-out frames
  are observed without one;
- ``white``: the level the sensor clipped at (the **saturation** part), or None
  when no training pixel saturated (nothing is clipped).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ...isp.stages import array_namespace
from .parts import Decision, Part


def expose(
    rgb: Any,
    relative_exposure: Any,
    calibration: Any,
    group: Any,
    reference_group: int,
    white: float | None = 1.0,
    gain: Any = None,
) -> Any:
    """Radiance -> the expected raw values of each ray's (or the image's) frame, clipped at ``white``."""
    xp = array_namespace(rgb)
    calibration = xp.asarray(calibration, dtype=xp.float32)
    is_reference = (xp.arange(calibration.shape[0]) == reference_group)[:, None]
    delta = xp.where(is_reference, 0.0, calibration)
    scale = xp.asarray(relative_exposure, dtype=xp.float32)[..., None] * (1.0 + xp.take(delta, group, axis=0))
    if gain is not None:
        rgb = rgb * gain
    exposed = rgb * scale
    return exposed if white is None else xp.minimum(exposed, white)


def decide_calibration(groups: Sequence[int], exposures: Sequence[float], setting: Any) -> Decision:
    """Per-group shutter corrections: learned when the training frames span several
    exposure groups (``groups``: their distinct groups; ``exposures``: their relative
    exposures; ``setting``: the single group's settings, for the reason)."""
    if len(groups) > 1:
        stops = float(np.log2(max(exposures) / min(exposures)))
        return Decision(Part.CALIBRATION, True, f"{len(groups)} exposure groups over {stops:.1f} stops: "
                        "a per-channel shutter correction is learned for each but the reference")  # fmt: skip
    return Decision(Part.CALIBRATION, False, f"one exposure group ({setting}): nothing to calibrate against")


def decide_saturation(saturated_share: float) -> Decision:
    """Clipping at white: on when some training pixels saturated (``saturated_share`` of them),
    so a saturated pixel only says "at least white"."""
    if saturated_share > 0:
        return Decision(Part.SATURATION, True, f"{100 * saturated_share:.3g} % of training pixels saturated: "
                        "predictions clip at white before the loss", 1.0)  # fmt: skip
    return Decision(Part.SATURATION, False, "no training pixel saturated: predictions are not clipped", None)
