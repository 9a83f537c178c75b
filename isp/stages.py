"""The develop's pixel stages: pure functions of numpy or jax.numpy arrays.

Each stage takes an image and explicit parameters and returns a new image; none
keeps state, none looks at globals. The array library is picked from the input
(:func:`array_namespace`): numpy arrays stay numpy, jax arrays (also tracers
inside ``jax.jit``) stay jax, so a NeRF render goes through the very same code
as a raw file. The functions respect JAX's strict dtype promotion and rank
promotion (no float64 appears, broadcasts are explicit).

Conventions: images are (..., 3) float32 (usually (H, W, 3)), linear unless
the name says sRGB; the saturation mask is (...) bool, True where a sensor site
clipped; scalars are Python floats or 0-d float32 arrays. In linear values 0 is
black and 1 is the sensor's clipping point of a neutral (after white balance).

The stages, in the order :mod:`rawnerf.isp.develop` applies them:

- :func:`apply_white_balance`: per-channel gains in camera RGB.
- :func:`clip_highlights`: clipped sensor sites -> neutral white (display only).
- :func:`camera_to_rec709`: a (3, 3) colour matrix.
- :func:`apply_exposure` with :func:`exposure_gain` / :func:`auto_exposure_gain`.
- :func:`tonemap_reinhard`, :func:`tonemap_aces`: optional global tone maps.
- :func:`linear_to_srgb` (the sRGB OETF / inverse EOTF of IEC 61966-2-1) and
  :func:`linear_to_display_srgb` (clip to [0, 1], then encode);
  :func:`srgb_to_linear` is the inverse.
- :func:`quantize`: sRGB in [0, 1] -> uint8 / uint16 code values
  (:func:`linear_to_display_codes` fuses the last three).
- :func:`orient`: EXIF orientation applied to the pixels.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..rawio import RawnerfError

#: Rec.709 / sRGB luminance weights (the Y row of RGB -> XYZ).
REC709_LUMA = (0.2126, 0.7152, 0.0722)
#: sRGB encoding constants (IEC 61966-2-1).
SRGB_LINEAR_LIMIT = 0.0031308
SRGB_ENCODED_LIMIT = 0.04045
#: Exposure offsets beyond this many stops are certainly a mistake.
MAX_ABS_EV = 64.0


def array_namespace(x: Any) -> Any:
    """``jax.numpy`` for jax arrays and tracers, ``numpy`` for everything else.

    jax is never imported here: if it is not loaded, ``x`` cannot be a jax array.
    """
    jax = sys.modules.get("jax")
    if jax is not None and isinstance(x, jax.Array):
        import jax.numpy as jnp

        return jnp
    return np


def _is_concrete(x: Any) -> bool:
    jax = sys.modules.get("jax")
    return jax is None or not isinstance(x, jax.core.Tracer)


def check_pixels(rgb: Any, source: str = "<array>") -> None:
    """Refuses what the stages cannot develop: a wrong shape, a non-float dtype, NaN or Inf.

    Args:
        rgb: (..., 3) float32 image, numpy or a concrete jax array (tracers
            inside ``jit`` are not checked).
        source: the file the pixels came from, for the message.

    Raises:
        RawnerfError: naming ``source`` and what is wrong.
    """
    shape = tuple(rgb.shape)
    if len(shape) < 1 or shape[-1] != 3:
        raise RawnerfError(source, f"expected an (..., 3) RGB image, got shape {shape}")
    if str(rgb.dtype) != "float32":
        raise RawnerfError(source, f"expected float32 pixels, got {rgb.dtype} (convert explicitly, never float64)")
    if _is_concrete(rgb):
        xp = array_namespace(rgb)
        # One sum is NaN/Inf if any value is (or if finite values overflow): count only then.
        if bool(xp.isfinite(xp.sum(rgb))):
            return
        bad = int(xp.count_nonzero(~xp.isfinite(rgb)))
        if bad:
            raise RawnerfError(source, f"{bad} pixel values are NaN or Inf; refusing to develop them")


def _channels(v: Any, ndim: int, xp: Any) -> Any:
    """(3,) -> (1, ..., 1, 3) float32 so it broadcasts without rank promotion."""
    return xp.reshape(xp.asarray(v, dtype=xp.float32), (1,) * (ndim - 1) + (3,))


def apply_white_balance(rgb: Any, gains: Any) -> Any:
    """Multiplies each camera channel by its white-balance gain.

    Args:
        rgb: (..., 3) float32 linear camera RGB.
        gains: (3,) float32 multipliers for R, G, B (the smallest usually 1).

    Returns:
        (..., 3) float32 white-balanced camera RGB.
    """
    xp = array_namespace(rgb)
    if xp is np and rgb.ndim >= 2 and rgb.flags.c_contiguous:
        # Broadcasting a (3,) row makes numpy loop over 3 elements at a time (~10x
        # slower); multiplying whole rows by the gains tiled along them is the same.
        width = rgb.shape[-2]
        rows = rgb.reshape(rgb.shape[:-2] + (width * 3,))
        return (rows * np.tile(np.asarray(gains, dtype=np.float32), width)).reshape(rgb.shape)
    return rgb * _channels(gains, rgb.ndim, xp)


def clip_highlights(rgb: Any, saturated: Any, level: float = 1.0) -> Any:
    """Clips the pixels where the sensor saturated to ``level`` in every channel (display path).

    After white balance a clipped site reads ``gain x 1`` instead of its true,
    unknown value, which tints blown highlights (magenta, with the usual red and
    blue gains above 1). With gains whose smallest is 1, every channel of a
    saturated pixel is known to be at least 1, so clipping them all at 1 turns a
    blown highlight into neutral white. Unsaturated pixels are untouched, so
    bright but valid colours keep their values above 1.

    Args:
        rgb: (..., 3) float32 white-balanced camera RGB.
        saturated: (...) bool, True where any site of the pixel reached the white level.
        level: the clipping level after white balance (the smallest gain).

    Returns:
        (..., 3) float32.
    """
    xp = array_namespace(rgb)
    if xp is np:
        # Saturated pixels are usually few: touch only those.
        out = rgb.copy()
        where = np.nonzero(saturated)
        out[where] = np.minimum(out[where], np.float32(level))
        return out
    return xp.where(saturated[..., None], xp.minimum(rgb, xp.float32(level)), rgb)


def camera_to_rec709(rgb: Any, rec709_from_camera: Any) -> Any:
    """Applies a (3, 3) colour matrix per pixel: ``out = M @ rgb``.

    Args:
        rgb: (..., 3) float32 white-balanced linear camera RGB.
        rec709_from_camera: (3, 3) float32, rows are output channels.

    Returns:
        (..., 3) float32 linear Rec.709 (sRGB primaries, D65 white); may be negative
        (out of gamut) or above 1.
    """
    xp = array_namespace(rgb)
    m = xp.asarray(rec709_from_camera, dtype=xp.float32)
    return xp.matmul(rgb, m.T)


def exposure_gain(ev: float, baseline_exposure: float = 0.0) -> float:
    """Linear gain of an exposure offset: ``2 ** (ev + baseline_exposure)``.

    Args:
        ev: user offset in stops (+1 = twice as bright).
        baseline_exposure: the DNG BaselineExposure in stops (how much the camera
            maker says to brighten a normal exposure), 0 for other formats.

    Raises:
        RawnerfError: a non-finite or absurd (beyond +-64 stops) offset.
    """
    total = float(ev) + float(baseline_exposure)
    if not np.isfinite(total) or abs(total) > MAX_ABS_EV:
        raise RawnerfError(None, f"exposure offset {total} EV must be finite and within +-{MAX_ABS_EV:g} EV")
    return float(2.0**total)


def auto_exposure_gain(rgb: Any, percentile: float = 97.0) -> Any:
    """The gain that maps the ``percentile``-th percentile of ``rgb``'s values to 1 (white).

    The percentile is taken over all channel values (as RawNeRF's display
    exposure does). A black image (percentile <= 1e-12) gets gain 1.

    Args:
        rgb: (..., 3) float32 linear image (before exposure).
        percentile: in (0, 100].

    Returns:
        0-d float32 gain, same array library as ``rgb``.
    """
    if not (0.0 < float(percentile) <= 100.0):
        raise RawnerfError(None, f"auto-exposure percentile {percentile} must be in (0, 100]")
    xp = array_namespace(rgb)
    value = xp.asarray(xp.percentile(xp.reshape(rgb, (-1,)), float(percentile)), dtype=xp.float32)
    tiny = xp.float32(1e-12)
    return xp.where(value > tiny, xp.float32(1.0) / xp.maximum(value, tiny), xp.float32(1.0))


def apply_exposure(rgb: Any, gain: Any) -> Any:
    """Scales linear ``rgb`` ((..., 3) float32) by a scalar ``gain`` (float or 0-d float32)."""
    xp = array_namespace(rgb)
    return rgb * xp.asarray(gain, dtype=xp.float32)


def luminance(rgb: Any) -> Any:
    """(...) float32 Rec.709 relative luminance Y of (..., 3) float32 linear Rec.709."""
    xp = array_namespace(rgb)
    return xp.matmul(rgb, xp.asarray(REC709_LUMA, dtype=xp.float32))


def tonemap_none(rgb: Any, white: float = 1.0) -> Any:
    """No tone map: ``rgb`` as it is (values above 1 clip at display)."""
    return rgb


def tonemap_reinhard(rgb: Any, white: float = 4.0) -> Any:
    """Extended Reinhard on luminance: ``Y -> Y (1 + Y / white^2) / (1 + Y)``, hue kept.

    Every channel of a pixel is scaled by the same factor, so hue and saturation
    survive; luminance ``white`` maps to 1 and everything above it clips.

    Args:
        rgb: (..., 3) float32 linear Rec.709 after exposure.
        white: the luminance that becomes display white, > 0.
    """
    if not (np.isfinite(white) and white > 0):
        raise RawnerfError(None, f"tone-map white {white} must be positive")
    xp = array_namespace(rgb)
    y = xp.maximum(luminance(rgb), xp.float32(0.0))
    scale = (xp.float32(1.0) + y * xp.float32(1.0 / (white * white))) / (xp.float32(1.0) + y)
    return rgb * scale[..., None]


def tonemap_aces(rgb: Any, white: float = 1.0) -> Any:
    """Narkowicz's fit of the ACES filmic curve, per channel: ``x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14)``.

    A contrasty S-curve with a soft shoulder; it reaches 1 near x = 10 and maps
    1 to about 0.8, so it is usually paired with an extra +0.5 to +1 EV.
    ``white`` is unused (the curve has a fixed shoulder); negatives become 0.

    Args:
        rgb: (..., 3) float32 linear Rec.709 after exposure.
    """
    xp = array_namespace(rgb)
    x = xp.maximum(rgb, xp.float32(0.0))
    num = x * (xp.float32(2.51) * x + xp.float32(0.03))
    den = x * (xp.float32(2.43) * x + xp.float32(0.59)) + xp.float32(0.14)
    return num / den


#: The global tone maps by name (the ``--tonemap`` choices).
TONEMAPS: Mapping[str, Callable[[Any, float], Any]] = MappingProxyType(
    {"none": tonemap_none, "reinhard": tonemap_reinhard, "aces": tonemap_aces}
)


def linear_to_srgb(x: Any) -> Any:
    """The sRGB encoding (OETF, IEC 61966-2-1; colour's ``eotf_inverse_sRGB``).

    ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x^(1/2.4) - 0.055``; negatives
    follow the linear segment and values above 1 the power law, as in colour.

    Args:
        x: (...) float32 linear values.

    Returns:
        (...) float32 encoded values.
    """
    xp = array_namespace(x)
    power = xp.float32(1.055) * xp.power(xp.maximum(x, xp.float32(SRGB_LINEAR_LIMIT)), xp.float32(1.0 / 2.4))
    return xp.where(x <= xp.float32(SRGB_LINEAR_LIMIT), x * xp.float32(12.92), power - xp.float32(0.055))


def srgb_to_linear(v: Any) -> Any:
    """The sRGB decoding (EOTF; colour's ``eotf_sRGB``), the inverse of :func:`linear_to_srgb`.

    Args:
        v: (...) float32 encoded values.

    Returns:
        (...) float32 linear values.
    """
    xp = array_namespace(v)
    base = (xp.maximum(v, xp.float32(SRGB_ENCODED_LIMIT)) + xp.float32(0.055)) * xp.float32(1.0 / 1.055)
    return xp.where(v <= xp.float32(SRGB_ENCODED_LIMIT), v * xp.float32(1.0 / 12.92), xp.power(base, xp.float32(2.4)))


_LUT_MANTISSA_BITS = 9
_LUT_SHIFT = 23 - _LUT_MANTISSA_BITS
_ONE_BITS = 0x3F800000  # float32 1.0


@functools.lru_cache(maxsize=4)
def _unit_srgb_tables(scale: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Tables of ``scale * srgb(x) + offset`` on [0, 1], indexed by float32 bit patterns.

    Segment i holds the floats whose bits shifted right by (23 - 9) equal i: 512
    segments per octave, so interpolating linearly in the low mantissa bits (which
    is linear in x within a segment) is exact to ~2e-7 relative. Returns the value
    at each segment's start and the slope per unit of the low bits.
    """
    n = (_ONE_BITS >> _LUT_SHIFT) + 2
    knots = (np.arange(n, dtype=np.int64) << _LUT_SHIFT).astype(np.uint32).view(np.float32).astype(np.float64)
    encoded = np.where(knots <= SRGB_LINEAR_LIMIT, 12.92 * knots, 1.055 * np.power(knots, 1 / 2.4) - 0.055)
    encoded = scale * encoded + offset
    values = encoded[:-1].astype(np.float32)
    slopes = (np.diff(encoded) / float(1 << _LUT_SHIFT)).astype(np.float32)
    values.setflags(write=False)
    slopes.setflags(write=False)
    return values, slopes


def _display_srgb_by_table(x: np.ndarray, scale: float, offset: float, out_dtype: Any) -> np.ndarray:
    """``scale * linear_to_srgb(clip(x, 0, 1)) + offset`` for float32 numpy ``x``, by table, as ``out_dtype``.

    About 2x faster than numpy's float32 ``power`` (measured here), and exact to
    ~2e-7 (see :func:`_unit_srgb_tables`). The clip happens on the bit patterns:
    non-negative float32 values order like their int32 bits and negative ones
    (-0.0 included) have negative bits, so clamping the bits to [0, bits(1.0)]
    clips the values to [0, 1]. Integer outputs truncate (the caller's offset of
    0.5 makes that rounding).
    """
    values, slopes = _unit_srgb_tables(scale, offset)
    bits = np.clip(np.ascontiguousarray(x, dtype=np.float32).view(np.int32), 0, _ONE_BITS)
    index = bits >> _LUT_SHIFT
    # Casting inside the ufunc loops (dtype=, out=) saves two passes over memory.
    frac = np.multiply(bits & np.int32((1 << _LUT_SHIFT) - 1), np.take(slopes, index), dtype=np.float32)
    out = np.empty(x.shape, dtype=out_dtype)
    np.add(np.take(values, index), frac, out=out, casting="unsafe")
    return out


def linear_to_display_srgb(x: Any) -> Any:
    """Clips linear ``x`` ((...) float32) to [0, 1] and sRGB-encodes it: the display's last stage.

    numpy inputs go through a table of the encoding (within 2e-7 of
    :func:`linear_to_srgb`, far below a 16-bit step); jax inputs through the formula.
    """
    xp = array_namespace(x)
    if xp is np and x.dtype == np.float32:
        return _display_srgb_by_table(x, 1.0, 0.0, np.float32)
    return linear_to_srgb(xp.clip(x, xp.float32(0.0), xp.float32(1.0)))


def quantize(srgb: Any, bits: int) -> Any:
    """sRGB-encoded [0, 1] values -> integer code values, rounded to nearest.

    Args:
        srgb: (...) float32, clipped to [0, 1] here.
        bits: 8 (uint8, 0..255) or 16 (uint16, 0..65535).
    """
    if bits not in (8, 16):
        raise RawnerfError(None, f"bit depth {bits} is not supported (8 or 16)")
    xp = array_namespace(srgb)
    top = xp.float32(2**bits - 1)
    scaled = xp.clip(srgb, xp.float32(0.0), xp.float32(1.0)) * top + xp.float32(0.5)
    return xp.floor(scaled).astype(xp.uint8 if bits == 8 else xp.uint16)


def linear_to_display_codes(x: Any, bits: int) -> Any:
    """:func:`linear_to_display_srgb` then :func:`quantize`: linear (...) float32 -> uint8 / uint16 codes.

    numpy inputs use a table already in code units (one pass instead of five);
    the result can differ from the two-step path by one code where a value falls
    within ~1e-5 of a rounding boundary.
    """
    if bits not in (8, 16):
        raise RawnerfError(None, f"bit depth {bits} is not supported (8 or 16)")
    xp = array_namespace(x)
    if xp is np and x.dtype == np.float32:
        # + 0.5 in the table, then truncation: rounding to nearest for these non-negative values.
        return _display_srgb_by_table(x, float(2**bits - 1), 0.5, np.uint8 if bits == 8 else np.uint16)
    return quantize(linear_to_display_srgb(x), bits)


def gray_world_means(rgb: Any, saturated: Any | None = None) -> Any:
    """(3,) float32 per-channel means of the unsaturated pixels: the gray-world neutral, unnormalised.

    Args:
        rgb: (..., 3) float32 linear camera RGB.
        saturated: (...) bool mask of pixels to leave out, or None for all.
    """
    xp = array_namespace(rgb)
    flat = xp.reshape(rgb, (-1, 3))
    if saturated is None:
        return xp.mean(flat, axis=0)
    weight = xp.reshape(~saturated, (-1, 1)).astype(xp.float32)
    count = xp.maximum(xp.sum(weight), xp.float32(1.0))
    return xp.sum(flat * weight, axis=0) / count


def orient(image: Any, orientation: int) -> Any:
    """Applies EXIF ``orientation`` (1..8) to (H, W, C) pixels so they display upright.

    1 as stored, 2 mirrored left-right, 3 rotated 180, 4 mirrored top-bottom,
    5 transposed, 6 rotated 90 clockwise, 7 transverse, 8 rotated 90 counter-clockwise.
    """
    xp = array_namespace(image)
    if orientation == 1:
        return image
    if orientation == 2:
        return xp.flip(image, axis=1)
    if orientation == 3:
        return xp.flip(image, axis=(0, 1))
    if orientation == 4:
        return xp.flip(image, axis=0)
    if orientation == 5:
        return xp.swapaxes(image, 0, 1)
    if orientation == 6:
        return xp.rot90(image, k=-1, axes=(0, 1))
    if orientation == 7:
        return xp.flip(xp.swapaxes(image, 0, 1), axis=(0, 1))
    if orientation == 8:
        return xp.rot90(image, k=1, axes=(0, 1))
    raise RawnerfError(None, f"EXIF orientation {orientation} is not one of 1..8")
