"""Camera-processed 8-bit previews, like the JPEG a phone stores beside its raw.

The preview is what a camera's own processing would show, not a faithful
develop: the mosaic is binned 2x2 (half resolution, no demosaic), white-balanced
and converted to Rec.709 by the inverse of the simulated colour matrix, denoised
(a 3x3 median, then a Gaussian blur that widens with the frame's relative noise),
brightened automatically so the mean luminance sits near 0.18 (dark frames are
lifted a lot, as phones do), with blown highlights rendered white, encoded
with the sRGB curve and quantised to 8 bits. Pose estimation (SIFT) runs well on
such previews even where the raw is too dark or noisy to match.

Shapes: DN mosaic (H, W) uint16 -> preview (H/2, W/2, 3) uint8 sRGB.
"""

from __future__ import annotations

import os

import numpy as np

from ..rawio import atomic_output, cfa_to_binned_rgb
from .camera import Sensor, as_shot_neutral, noise_profile, rec709_from_camera_matrix

_F32 = np.float32
#: Mean luminance the automatic brightening aims for (a mid grey).
TARGET_MEAN = 0.18
#: Brightening is limited to this range of gains.
GAIN_RANGE = (0.25, 256.0)


def srgb_from_linear(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 encoding of (..., 3) float32 linear values in [0, 1]."""
    x = np.clip(linear, 0, 1).astype(_F32)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, _F32(1 / 2.4)) - 0.055).astype(_F32)


def preview_from_dn(dn: np.ndarray, sensor: Sensor, iso: float) -> np.ndarray:
    """The (H/2, W/2, 3) uint8 sRGB preview of an (H, W) uint16 raw mosaic taken at ``iso``."""
    from scipy import ndimage

    camera_rgb, _ = cfa_to_binned_rgb(
        dn, sensor.cfa_pattern, np.asarray(sensor.black_level, dtype=_F32), sensor.white_level
    )
    neutral = as_shot_neutral(sensor)
    # Clip white-balanced channels at the level where the first one saturates, so
    # blown highlights turn white instead of magenta (as in-camera processing does).
    balanced = np.minimum(camera_rgb / neutral, _F32(1.0 / float(np.max(neutral))))
    rgb = (balanced * neutral) @ rec709_from_camera_matrix(sensor).T
    luminance = rgb @ np.array([0.2126, 0.7152, 0.0722], dtype=_F32)
    gain = float(np.clip(TARGET_MEAN / max(float(np.mean(np.clip(luminance, 0, 1))), 1e-6), *GAIN_RANGE))
    # Denoise in proportion to the relative noise at the frame's mean level (from its noise profile).
    s, o = noise_profile(sensor, iso)[1]
    level = max(float(np.mean(np.clip(camera_rgb[..., 1], 0, 1))), 1e-6)
    sigma = float(np.clip(4.0 * np.sqrt(s * level + o) / level, 0.5, 2.0))
    rgb = ndimage.median_filter(rgb, size=(3, 3, 1), mode="nearest")
    rgb = ndimage.gaussian_filter(rgb, sigma=(sigma, sigma, 0), mode="nearest")
    return np.round(255 * srgb_from_linear(rgb * _F32(gain))).astype(np.uint8)


def write_jpeg(path: str | os.PathLike[str], image: np.ndarray, quality: int = 92) -> None:
    """Writes (H, W, 3) uint8 sRGB as a baseline JPEG, atomically."""
    from PIL import Image

    with atomic_output(path) as tmp:
        Image.fromarray(image).save(tmp, format="JPEG", quality=quality)
