"""Synthetic raw captures whose correct develop is known: the develop run backwards.

For tests and the agreement benchmark:

- :func:`colour_chart`: an (H, W, 3) float32 linear Rec.709 test image: the 24
  ColorChecker patches (colour's "ColorChecker24 - After November 2014" data,
  adapted D50 -> D65 by Bradford), a neutral ramp from black to 1.25 (so the top
  end saturates the sensor) and a smooth hue sweep.
- :func:`raw_from_rec709`: the Bayer mosaic a camera with ``metadata``'s colour
  tags records for a scene whose DNG develop (as-shot white, no exposure change)
  is the given linear Rec.709 image. It inverts :class:`ColourTransform`
  (``camera = (M diag(g))^-1 rec709``), scales to DN between black and white,
  rounds and clips at the white level (so bright areas really saturate).
- :func:`camera_from_rec709`: the same inversion without the mosaic, (H, W, 3)
  camera RGB.

Because each 2x2 tile is filled with one pixel's R, G, G, B values,
:func:`rawnerf.rawio.bin_bayer` returns the camera RGB exactly (up to DN
rounding) and the develop recovers the chart wherever nothing clipped.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from rawnerf.isp.colour_dng import D50_XY, D65_XY, ColourTransform, bradford, colour_transform_from_neutral, xyz_from_rec709
from rawnerf.rawio import Metadata, RawImage


def load_colour() -> Any:
    """colour-science (the oracle of tests and benchmarks), imported without its matplotlib notice.

    The develop itself never imports it (2-3 s with matplotlib installed).
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Matplotlib.*")
        import colour

    return colour


def colour_chart(height: int = 64, width: int = 96) -> np.ndarray:
    """(height, width, 3) float32 linear Rec.709: ColorChecker patches, neutral ramp, hue sweep.

    The top two thirds hold the 24 patches (6 x 4); below, a left-to-right
    neutral ramp from 0 to 1.25 and, at the bottom, a hue sweep at mid grey.
    """
    colour = load_colour()
    chart = colour.CCS_COLOURCHECKERS["ColorChecker24 - After November 2014"]
    xyy = np.array(list(chart.data.values()), dtype=np.float64)
    xyz_d50 = colour.xyY_to_XYZ(xyy)
    xyz_d65 = xyz_d50 @ bradford(D50_XY, D65_XY).T
    patches = np.clip(xyz_d65 @ np.linalg.inv(xyz_from_rec709()).T, 0.0, None)

    out = np.zeros((height, width, 3), dtype=np.float64)
    top = (2 * height) // 3
    rows = np.minimum((np.arange(top) * 4) // max(top, 1), 3)
    cols = np.minimum((np.arange(width) * 6) // width, 5)
    out[:top] = patches[rows[:, None] * 6 + cols[None, :]]
    ramp_rows = (height - top + 1) // 2
    ramp = np.linspace(0.0, 1.25, width)
    out[top : top + ramp_rows] = ramp[None, :, None]
    hue = np.linspace(0.0, 2 * np.pi, width, endpoint=False)
    sweep = 0.18 * (1.0 + 0.6 * np.stack([np.cos(hue), np.cos(hue - 2.094), np.cos(hue + 2.094)], axis=-1))
    out[top + ramp_rows :] = sweep[None, :, :]
    return out.astype(np.float32)


def camera_from_rec709(rec709: np.ndarray, transform: ColourTransform) -> np.ndarray:
    """(H, W, 3) float32 camera RGB whose develop with ``transform`` is ``rec709`` ((H, W, 3) float32 linear)."""
    matrix = transform.rec709_from_raw_camera().astype(np.float64)
    camera = rec709.astype(np.float64) @ np.linalg.inv(matrix).T
    return camera.astype(np.float32)


def raw_from_rec709(
    rec709: np.ndarray,
    metadata: Metadata,
    *,
    cfa_pattern: str = "RGGB",
    black_level: float = 512.0,
    white_level: float = 16383.0,
) -> RawImage:
    """The (2H, 2W) mosaic whose as-shot DNG develop is ``rec709`` ((H, W, 3) float32 linear Rec.709).

    Args:
        rec709: the scene as the develop should render it (1 = a neutral at clipping).
        metadata: colour tags and AsShotNeutral of the simulated camera.
        cfa_pattern: Bayer phase of the mosaic.
        black_level, white_level: DN levels.

    Returns:
        A :class:`RawImage` (source "") ready for :func:`rawnerf.rawio.write_dng`.
    """
    transform = colour_transform_from_neutral(metadata, metadata.as_shot_neutral, white_balance="as-shot")
    camera = camera_from_rec709(rec709, transform).astype(np.float64)
    dn = np.clip(np.round(black_level + camera * (white_level - black_level)), 0, white_level)
    h, w = rec709.shape[:2]
    cfa = np.empty((2 * h, 2 * w), dtype=np.uint16)
    channel = {"R": 0, "G": 1, "B": 2}
    for k, letter in enumerate(cfa_pattern):
        dy, dx = divmod(k, 2)
        cfa[dy::2, dx::2] = dn[..., channel[letter]].astype(np.uint16)
    return RawImage(
        cfa=cfa,
        cfa_pattern=cfa_pattern,
        black_level=np.full((2, 2), black_level, dtype=np.float32),
        white_level=float(white_level),
        metadata=metadata,
    )
