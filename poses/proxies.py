"""8-bit SfM proxy images developed from linear raw data, bright enough to pose dark frames.

COLMAP's SIFT detector thresholds absolute contrast, so a frame 6 stops under
exposed, developed normally, yields no keypoints and is silently left out. A proxy
is instead developed for matching, not for looking at:

1. area-average ``f`` x ``f`` blocks (``f`` from :func:`proxy_factor`, so the
   longer side fits ``max_size``); averaging 4 pixels halves the noise;
2. white balance (as-shot gains, else gray world);
3. denoise: a 3x3 median (hot pixels), then a gaussian whose width grows as the
   frame's signal-to-noise ratio falls (noise measured from neighbouring-pixel
   differences before filtering, signal as the median level), so bright frames
   stay sharp;
4. auto exposure: a low percentile of the gray level maps to black and the
   median to ``key`` (mid gray); highlights clip. Mid-tones, not highlights, set
   the exposure because a normal frame's highlights are clipped by the sensor
   while an under-exposed frame's are not: keyed on mid-tones, dark and normal
   frames of one scene come out alike;
5. a mild gamma (1 / 2.2) and 8-bit quantisation.

Geometry: proxy pixel (i, j) covers binned pixels rows ``f*i .. f*i+f-1``,
columns ``f*j .. f*j+f-1``; a remainder of fewer than ``f`` rows/columns at the
bottom/right is dropped. Intrinsics solved on proxies go back to the binned grid
with ``Intrinsics.scaled(f, f, binned_width, binned_height)`` exactly.

Shapes: input (H, W, 3) float32 linear camera RGB, 0 = black, 1 = white, negative
below black (what :func:`rawnerf.rawio.bin_bayer` returns); output (h, w, 3) uint8.
Everything stays float32.
"""

from __future__ import annotations

import math
import os

import numpy as np
from scipy import ndimage

from ..rawio import RawImage, bin_bayer

#: Default longest side of a proxy (SIFT on ~1600 px is COLMAP's own default cap).
DEFAULT_MAX_SIZE = 1600
_MAD_TO_SIGMA = 1.4826
_MAX_DENOISE_SIGMA = 3.0


def proxy_factor(height: int, width: int, max_size: int) -> int:
    """The integer block size that brings the longer side of an image to ``max_size`` or less."""
    return max(1, math.ceil(max(height, width) / max_size))


def white_balance_gains(as_shot_neutral: np.ndarray) -> np.ndarray:
    """(3,) camera RGB of the white (AsShotNeutral) -> (3,) float32 gains, green = 1."""
    neutral = np.asarray(as_shot_neutral, dtype=np.float64).reshape(3)
    if not np.all(neutral > 0):
        raise ValueError(f"as-shot neutral must be positive, got {neutral}")
    return (neutral[1] / neutral).astype(np.float32)


def gray_world_gains(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 linear camera RGB -> (3,) float32 gains that make the mean gray, green = 1.

    Falls back to unit gains when a channel's mean is not positive (a black frame).
    """
    means = rgb.reshape(-1, 3).mean(axis=0, dtype=np.float64)
    if not np.all(means > 0):
        return np.ones(3, dtype=np.float32)
    return (means[1] / means).astype(np.float32)


def downscale_blocks(rgb: np.ndarray, factor: int) -> np.ndarray:
    """(H, W, C) float32 -> (H // f, W // f, C) float32 means of f x f blocks (remainder dropped)."""
    if factor == 1:
        return rgb
    h, w = rgb.shape[0] // factor, rgb.shape[1] // factor
    blocks = rgb[: h * factor, : w * factor].reshape(h, factor, w, factor, rgb.shape[2])
    return blocks.mean(axis=(1, 3), dtype=np.float32)


def noise_sigma(gray: np.ndarray) -> float:
    """Robust noise standard deviation of an (H, W) float32 image (MAD of horizontal differences).

    Texture inflates it a little; in the dark frames where it matters, noise dominates.
    """
    diff = gray[:, 1:] - gray[:, :-1]
    mad = float(np.median(np.abs(diff - np.median(diff))))
    return _MAD_TO_SIGMA * mad / math.sqrt(2.0)


def proxy_from_linear(
    rgb: np.ndarray,
    gains: np.ndarray | None = None,
    *,
    max_size: int = DEFAULT_MAX_SIZE,
    key: float = 0.18,
    low: float = 0.5,
    denoise_sigma: float = 0.7,
    target_snr: float = 20.0,
    gamma: float = 1.0 / 2.2,
) -> np.ndarray:
    """Develops an 8-bit SfM proxy from linear camera RGB (steps in the module docstring).

    Args:
        rgb: (H, W, 3) float32 linear camera RGB, 1 = white level.
        gains: (3,) white-balance gains (:func:`white_balance_gains`); None = gray world.
        max_size: longest side of the proxy, pixels (an integer block average).
        key: linear level (0..1) the median gray level is mapped to; brighter
            parts clip, like a camera's auto exposure (not a highlight percentile,
            so a bright window or lamp does not leave the rest of a dark frame dark).
        low: percentile (0..100) of the gray level mapped to black.
        denoise_sigma: the smallest gaussian sigma, proxy pixels.
        target_snr: the gaussian widens (up to 3 px) until the noise is about
            1/target_snr of the median level.
        gamma: exponent applied to the exposed level.

    Returns:
        (h, w, 3) uint8 with h = H // f, w = W // f, f = :func:`proxy_factor`.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    rgb = rgb.astype(np.float32, copy=False)
    small = downscale_blocks(rgb, proxy_factor(rgb.shape[0], rgb.shape[1], max_size))
    gains = gray_world_gains(small) if gains is None else np.asarray(gains, dtype=np.float32).reshape(3)
    balanced = small * gains
    # Measure the noise before any filtering: a median filter correlates neighbours
    # and would hide most of it from the difference-based estimate.
    sigma_n = noise_sigma(balanced.mean(axis=2))
    balanced = ndimage.median_filter(balanced, size=(3, 3, 1), mode="nearest")
    level = float(np.median(balanced.mean(axis=2)))
    # Gaussian smoothing of width s divides white noise by about 2 sqrt(pi) s.
    needed = sigma_n * target_snr / (2.0 * math.sqrt(math.pi) * level) if level > 0 else _MAX_DENOISE_SIGMA
    sigma = float(np.clip(needed, denoise_sigma, _MAX_DENOISE_SIGMA))
    if sigma > 0:
        balanced = ndimage.gaussian_filter(balanced, sigma=(sigma, sigma, 0.0), mode="nearest", truncate=3.0)
    gray = balanced.mean(axis=2)
    black = max(float(np.percentile(gray, low)), 0.0)
    mid = float(np.median(gray)) - black
    if not mid > 0:
        mid = max(float(gray.max()) - black, 1e-6)  # a mostly black frame: expose what there is
    scale = np.float32(key / mid)
    levels = np.clip((balanced - np.float32(black)) * scale, np.float32(0.0), np.float32(1.0))
    encoded = np.power(levels, np.float32(gamma))
    return np.round(encoded * np.float32(255.0)).astype(np.uint8)


def proxy_from_raw(raw: RawImage, *, max_size: int = DEFAULT_MAX_SIZE) -> np.ndarray:
    """A :class:`~rawnerf.rawio.RawImage` -> (h, w, 3) uint8 proxy of its 2x2-binned image.

    White balance from the file's as-shot neutral when it has one, else gray world.
    """
    rgb, _ = bin_bayer(raw)
    neutral = raw.metadata.as_shot_neutral
    gains = white_balance_gains(neutral) if neutral is not None and np.all(np.asarray(neutral) > 0) else None
    return proxy_from_linear(rgb, gains, max_size=max_size)


def write_proxy(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Writes an (h, w, 3) or (h, w) uint8 image as PNG or JPEG (by extension), atomically."""
    from ..isp.output import write_display_image

    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"proxy must be uint8, got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    write_display_image(path, np.ascontiguousarray(image))
