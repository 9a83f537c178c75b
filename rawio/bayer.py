"""Binning a Bayer mosaic to half-resolution linear camera RGB.

Each 2x2 tile of the mosaic (one R, two G, one B site, in any of the four phases
RGGB, BGGR, GRBG, GBRG) becomes one RGB pixel:

    x_site = (dn - black_site) / (white - black_site)
    rgb    = (x_R, (x_G1 + x_G2) / 2, x_B)

so every output channel is *measured*, none is interpolated. Values below black
stay negative (clipping them would bias the mean of dark, noisy pixels, which the
RawNeRF loss relies on); values are clipped above at 1, since the sensor saturated
there. A pixel is marked saturated when any of its four sites is at or above the
white level.

Odd sizes: the last row (if H is odd) and the last column (if W is odd) are
dropped, so output pixel (i, j) always covers mosaic rows 2i, 2i+1 and columns
2j, 2j+1 and the phase of the tile never changes.

Shapes: mosaic (H, W) uint16 DN; output (H // 2, W // 2, 3) float32, mask
(H // 2, W // 2) bool. Everything stays float32; nothing is promoted to float64.

Speed: the work is split into row bands processed by a small thread pool (numpy
releases the GIL in its loops), which brings binning to about a fifth of the
LibRaw decode time of a camera file (see ``bench/rawio.py``).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .raw import RawImage

_CHANNEL = {"R": 0, "G": 1, "B": 2}
_BANDS_PER_THREAD = 4


def bin_bayer(raw: RawImage) -> tuple[np.ndarray, np.ndarray]:
    """Bins ``raw``'s mosaic into (H/2, W/2, 3) float32 linear camera RGB.

    Returns:
        rgb: (H // 2, W // 2, 3) float32, 0 = black, 1 = white, negative below black.
        saturated: (H // 2, W // 2) bool, True where any site reached the white level.
    """
    return cfa_to_binned_rgb(raw.cfa, raw.cfa_pattern, raw.black_level, raw.white_level)


def _site_weights(cfa_pattern: str, black_level: np.ndarray, white_level: float) -> tuple[list, np.ndarray]:
    """Per site: (dy, dx, channel, scale); and the (3,) offset to subtract per channel."""
    sites = []
    offset = np.zeros(3, dtype=np.float32)
    for k, letter in enumerate(cfa_pattern):
        dy, dx = divmod(k, 2)
        black = np.float32(black_level[dy, dx])
        scale = np.float32(1.0) / (np.float32(white_level) - black)
        if letter == "G":
            scale = scale * np.float32(0.5)  # two greens are averaged
        c = _CHANNEL[letter]
        sites.append((dy, dx, c, scale))
        offset[c] += black * scale
    return sites, offset


def _bin_band(cfa: np.ndarray, sites: list, offset: np.ndarray, white: int, out: np.ndarray, sat: np.ndarray) -> None:
    """Bins an even-sized band of the mosaic into ``out`` (h, w, 3) and ``sat`` (h, w)."""
    tiles = cfa.reshape(cfa.shape[0] // 2, 2, cfa.shape[1] // 2, 2)
    green = None
    for dy, dx, c, scale in sites:
        site = tiles[:, dy, :, dx]
        if c != 1:
            plane = site * scale
            plane -= offset[c]
            out[..., c] = plane
        elif green is None:
            green = site * scale
        else:
            green += site * scale
    green -= offset[1]
    out[..., 1] = green
    # Any of a tile's four sites at white: compare once, then OR the pairs of bytes
    # (x pairs through a uint16 view) and the pairs of rows.
    hit = (cfa >= white).view(np.uint16)
    np.not_equal(hit[0::2] | hit[1::2], 0, out=sat)
    if sat.any():
        # Only saturated pixels can exceed 1: clip just those.
        ys, xs = np.nonzero(sat)
        out[ys, xs] = np.minimum(out[ys, xs], np.float32(1.0))


def cfa_to_binned_rgb(
    cfa: np.ndarray, cfa_pattern: str, black_level: np.ndarray, white_level: float, *, threads: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bin_bayer` on bare arrays: (H, W) uint16 mosaic -> (H/2, W/2, 3), (H/2, W/2) mask."""
    if cfa.ndim != 2 or cfa.dtype != np.uint16:
        raise ValueError(f"cfa must be (H, W) uint16, got {cfa.shape} {cfa.dtype}")
    h2, w2 = cfa.shape[0] // 2, cfa.shape[1] // 2
    even = np.ascontiguousarray(cfa[: 2 * h2, : 2 * w2])
    sites, offset = _site_weights(cfa_pattern, np.asarray(black_level), white_level)
    white = int(np.ceil(white_level))
    rgb = np.empty((h2, w2, 3), dtype=np.float32)
    saturated = np.empty((h2, w2), dtype=bool)
    threads = threads or min(os.cpu_count() or 1, 8)
    n_bands = max(1, min(h2, threads * _BANDS_PER_THREAD))
    rows = np.linspace(0, h2, n_bands + 1).astype(int)
    bands = [(int(a), int(b)) for a, b in zip(rows[:-1], rows[1:]) if b > a]
    if threads == 1 or len(bands) == 1:
        for a, b in bands:
            _bin_band(even[2 * a : 2 * b], sites, offset, white, rgb[a:b], saturated[a:b])
    else:
        with ThreadPoolExecutor(threads) as pool:
            jobs = [
                pool.submit(_bin_band, even[2 * a : 2 * b], sites, offset, white, rgb[a:b], saturated[a:b])
                for a, b in bands
            ]
            for job in jobs:
                job.result()
    return rgb, saturated
