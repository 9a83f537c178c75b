"""Procedural textures: albedo and emission patterns rich in features for SIFT matching.

A texture is a square RGB image (S, S, 3) float32 that tiles the plane with
period ``tile_m`` metres in both surface coordinates (the ``uv`` charts of
:mod:`rawnerf.synth.geometry`), stored with its mip pyramid so that a ray
sampling a distant or grazing surface reads a pre-filtered texel instead of
aliasing: :func:`sample_texture` picks two mip levels from the ray's footprint
(metres on the surface covered by one pixel) and blends them trilinearly.

Images are made by :func:`procedural_albedo` from layers that give a feature
detector something at every scale: periodic multi-octave value noise, a checker,
stripes, soft blobs of palette colours and rows of glyph-like marks ("text").
Every layer is periodic in the tile, so textures have no seams. Values are linear
Rec.709 reflectances in [0, 1] (albedo) or relative radiance (emission patterns,
scaled by the material's emission).

All randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

_F32 = np.float32


@dataclasses.dataclass(frozen=True, eq=False)
class Texture:
    """A tiling texture and its mip pyramid, flattened for gathers.

    ``texels`` holds every level's (S_l * S_l, 3) float32 rows one after another:
    level l has side ``size >> l`` and starts at row ``offsets[l]``.
    """

    texels: np.ndarray  # (sum_l S_l^2, 3) float32
    offsets: np.ndarray  # (levels,) int64 first row of each level
    size: int  # S, side of level 0 in texels
    tile_m: float  # metres covered by one period of the texture

    @property
    def levels(self) -> int:
        return int(self.offsets.size)

    def level_image(self, level: int) -> np.ndarray:
        """(S_l, S_l, 3) float32 view of one mip level."""
        side = self.size >> level
        start = int(self.offsets[level])
        return self.texels[start : start + side * side].reshape(side, side, 3)


def texture_from_image(image: np.ndarray, tile_m: float, min_side: int = 4) -> Texture:
    """A :class:`Texture` from a (S, S, 3) float32 image (S a power of two) covering ``tile_m`` metres."""
    image = np.asarray(image, dtype=_F32)
    side = image.shape[0]
    if image.shape != (side, side, 3) or side & (side - 1):
        raise ValueError(f"texture image must be (S, S, 3) with S a power of two, got {image.shape}")
    levels = [image]
    while levels[-1].shape[0] > min_side:
        im = levels[-1]
        levels.append(0.25 * (im[0::2, 0::2] + im[1::2, 0::2] + im[0::2, 1::2] + im[1::2, 1::2]))
    offsets = np.cumsum([0] + [lv.shape[0] ** 2 for lv in levels[:-1]]).astype(np.int64)
    texels = np.concatenate([lv.reshape(-1, 3) for lv in levels]).astype(_F32)
    return Texture(texels=texels, offsets=offsets, size=side, tile_m=float(tile_m))


def constant_texture(rgb: Sequence[float]) -> Texture:
    """A uniform texture (4 x 4 texels, one level)."""
    return texture_from_image(np.broadcast_to(np.asarray(rgb, dtype=_F32), (4, 4, 3)), tile_m=1.0)


def sample_texture(texture: Texture, uv: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """Trilinearly filtered texture values at surface points.

    Args:
        uv: (2, N) float32 surface coordinates, m.
        footprint_m: (N,) float32 width of one pixel's footprint on the surface, m.

    Returns:
        (3, N) float32 texture values.
    """
    scale = _F32(texture.size / texture.tile_m)
    su = uv[0] * scale
    sv = uv[1] * scale
    with np.errstate(divide="ignore"):
        level = np.log2(np.maximum(footprint_m * scale, _F32(1e-6)))
    level = np.clip(level, 0, texture.levels - 1).astype(_F32)
    l0 = np.floor(level).astype(np.int64)
    l1 = np.minimum(l0 + 1, texture.levels - 1)
    w1 = (level - l0).astype(_F32)
    out = _bilinear(texture, su, sv, l0)
    blend = w1 > 0
    if np.any(blend):
        out[:, blend] += w1[blend] * (_bilinear(texture, su[blend], sv[blend], l1[blend]) - out[:, blend])
    return out


def _bilinear(texture: Texture, su: np.ndarray, sv: np.ndarray, level: np.ndarray) -> np.ndarray:
    """(3, N) wrapped bilinear lookup at level-0 texel coordinates (su, sv) on per-point ``level``."""
    side = (texture.size >> level).astype(np.int64)
    inv = (_F32(1) / (np.int64(1) << level)).astype(_F32)
    x = su * inv - _F32(0.5)
    y = sv * inv - _F32(0.5)
    x0f = np.floor(x)
    y0f = np.floor(y)
    fx = (x - x0f).astype(_F32)
    fy = (y - y0f).astype(_F32)
    x0 = np.mod(x0f.astype(np.int64), side)
    y0 = np.mod(y0f.astype(np.int64), side)
    x1 = np.where(x0 + 1 == side, 0, x0 + 1)
    y1 = np.where(y0 + 1 == side, 0, y0 + 1)
    base = texture.offsets[level]
    row0 = base + y0 * side
    row1 = base + y1 * side
    t = texture.texels
    top = t[row0 + x0] + fx[:, None] * (t[row0 + x1] - t[row0 + x0])
    bottom = t[row1 + x0] + fx[:, None] * (t[row1 + x1] - t[row1 + x0])
    return (top + fy[:, None] * (bottom - top)).T.astype(_F32, copy=False)


# --- procedural images ------------------------------------------------------------------------


def _wrap_interp(side: int, cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upsampling a periodic 1-D lattice of ``cells`` to ``side``: (i0, i1, smoothstep weight of i1)."""
    x = (np.arange(side) + 0.5) * cells / side - 0.5
    i0 = np.floor(x).astype(np.int64)
    f = x - i0
    return i0 % cells, (i0 + 1) % cells, (f * f * (3 - 2 * f)).astype(_F32)


def value_noise(rng: np.random.Generator, side: int, octaves: Sequence[int], persistence: float = 0.6) -> np.ndarray:
    """(side, side) float32 periodic multi-octave value noise, normalised to [0, 1].

    ``octaves`` are lattice cell counts per period (e.g. 4, 8, 16, 32); octave j
    has amplitude persistence ** j.
    """
    total = np.zeros((side, side), dtype=_F32)
    for j, cells in enumerate(octaves):
        lattice = rng.random((cells, cells), dtype=_F32)
        i0, i1, f = _wrap_interp(side, cells)
        rows = lattice[i0] + f[:, None] * (lattice[i1] - lattice[i0])  # (side, cells)
        total += _F32(persistence**j) * (rows[:, i0] + f[None, :] * (rows[:, i1] - rows[:, i0]))
    lo, hi = total.min(), total.max()
    return ((total - lo) / max(float(hi - lo), 1e-9)).astype(_F32)


def _paint(image: np.ndarray, y0: int, y1: int, x0: int, x1: int, rgb: np.ndarray) -> None:
    """Fills rows y0..y1-1, columns x0..x1-1 with ``rgb``, wrapping around the tile."""
    side = image.shape[0]
    if y0 >= 0 and y1 <= side and x0 >= 0 and x1 <= side:
        image[y0:y1, x0:x1] = rgb
    else:
        image[np.ix_(np.arange(y0, y1) % side, np.arange(x0, x1) % side)] = rgb


def _paint_disc(image: np.ndarray, cy: float, cx: float, radius: float, rgb: np.ndarray, alpha: float) -> None:
    """Blends a soft-edged disc of ``rgb`` over ``image``, wrapping around the tile."""
    side = image.shape[0]
    r = int(np.ceil(radius)) + 1
    y0, x0 = int(cy) - r, int(cx) - r
    n = 2 * r + 1
    ys = np.arange(y0, y0 + n)
    xs = np.arange(x0, x0 + n)
    dist = np.hypot(ys[:, None] + 0.5 - cy, xs[None, :] + 0.5 - cx)
    cover = (alpha * np.clip(radius - dist + 0.5, 0, 1)).astype(_F32)[..., None]
    if y0 >= 0 and y0 + n <= side and x0 >= 0 and x0 + n <= side:
        win: tuple = (slice(y0, y0 + n), slice(x0, x0 + n))
    else:
        win = np.ix_(ys % side, xs % side)
    image[win] = image[win] * (1 - cover) + rgb * cover


def _paint_marks(rng: np.random.Generator, image: np.ndarray, glyph_px: int, rgb: np.ndarray, lines: int) -> None:
    """Rows of words made of random stroke glyphs, like print seen from afar."""
    side = image.shape[0]
    line_h = int(glyph_px * 1.8)
    stroke = max(1, glyph_px // 5)
    y0s = rng.choice(
        np.arange(0, side - line_h, line_h), size=min(lines, max(1, (side - line_h) // line_h)), replace=False
    )
    for y0 in y0s:
        x = int(rng.integers(0, side // 4))
        x_end = int(x + rng.integers(side // 3, side))
        while x < x_end:
            for _ in range(int(rng.integers(2, 8))):  # one word
                gw = int(glyph_px * rng.uniform(0.5, 0.9))
                for _ in range(int(rng.integers(1, 4))):  # strokes of one glyph
                    if rng.random() < 0.5:
                        sx = x + int(rng.integers(0, max(1, gw - stroke)))
                        _paint(image, y0, y0 + glyph_px, sx, sx + stroke, rgb)
                    else:
                        sy = y0 + int(rng.integers(0, max(1, glyph_px - stroke)))
                        _paint(image, sy, sy + stroke, x, x + gw, rgb)
                x += gw + stroke + 1
            x += glyph_px  # word gap


def procedural_albedo(
    rng: np.random.Generator,
    palette: Sequence[Sequence[float]],
    *,
    side: int = 512,
    noise_octaves: Sequence[int] = (4, 8, 16, 32, 64),
    noise_contrast: float = 0.5,
    checker_cells: int = 0,
    checker_contrast: float = 0.25,
    stripe_cycles: int = 0,
    stripe_contrast: float = 0.3,
    blobs: int = 40,
    blob_radius_px: tuple[float, float] = (3.0, 30.0),
    mark_lines: int = 0,
    mark_px: int = 10,
) -> np.ndarray:
    """A (side, side, 3) float32 albedo image in [0.02, 0.95], periodic in both axes.

    Args:
        palette: (K >= 3, 3) linear Rec.709 colours: the first two are blended by
            the noise, the rest paint blobs; marks use a darkened first colour.
        checker_cells: cells per period of a checker (0: none; even for tiling).
        stripe_cycles: stripe repeats per period along a random lattice direction (0: none).
        blobs: number of soft discs of palette colours.
        mark_lines: number of text-like lines of glyph strokes (0: none), ``mark_px`` tall.
    """
    pal = np.asarray(palette, dtype=_F32)
    noise = value_noise(rng, side, noise_octaves)
    mix = np.clip(0.5 + noise_contrast * (noise - 0.5) * 2, 0, 1)[..., None]
    image = pal[0] * (1 - mix) + pal[1] * mix
    coords = np.arange(side)
    if checker_cells:
        cell = coords * checker_cells // side
        check = ((cell[:, None] + cell[None, :]) % 2).astype(_F32)
        image = image * (1 + checker_contrast * (2 * check - 1))[..., None]
    if stripe_cycles:
        ky, kx = int(rng.integers(0, 3)), stripe_cycles
        phase = 2 * np.pi * (ky * coords[:, None] + kx * coords[None, :]) / side
        stripe = np.clip(2.5 * np.sin(phase), -1, 1).astype(_F32)
        image = image * (1 + stripe_contrast * stripe)[..., None]
    image = np.ascontiguousarray(image, dtype=_F32)
    for _ in range(blobs):
        rgb = pal[int(rng.integers(0, len(pal)))] * _F32(rng.uniform(0.6, 1.3))
        radius = float(np.exp(rng.uniform(np.log(blob_radius_px[0]), np.log(blob_radius_px[1]))))
        _paint_disc(image, rng.uniform(0, side), rng.uniform(0, side), radius, rgb, float(rng.uniform(0.5, 1.0)))
    if mark_lines:
        _paint_marks(rng, image, mark_px, pal[0] * _F32(0.15), mark_lines)
    return np.clip(image, 0.02, 0.95).astype(_F32)


def sky_pattern(rng: np.random.Generator, side: int = 256) -> np.ndarray:
    """(side, side, 3) float32 relative sky radiance seen through a window, about 0.3..1.

    Row 0 is the bottom of the window (v = 0 of a quad chart): a bright horizon
    fading to blue above, with soft clouds; periodic like every texture here.
    """
    height = (np.arange(side, dtype=_F32) + 0.5) / side
    horizon = np.array([1.0, 0.95, 0.85], dtype=_F32)
    zenith = np.array([0.35, 0.55, 1.0], dtype=_F32)
    grad = np.sqrt(height)[:, None, None]
    sky = horizon * (1 - grad) + zenith * grad
    clouds = value_noise(rng, side, (4, 8, 16, 32), persistence=0.55)[..., None]
    cover = np.clip((clouds - 0.45) * 2.5, 0, 1)
    sky = sky * (1 - cover) + np.array([1.0, 1.0, 1.0], dtype=_F32) * cover
    return np.broadcast_to(sky, (side, side, 3)).astype(_F32)
