"""The sensor simulator: scene radiance -> exposure -> camera RGB -> Bayer mosaic -> noisy DN.

The model, per mosaic site (y, x) of colour c (R, G or B by the CFA phase):

1. Colour: camera RGB = M @ rec709, where M = ColorMatrix @ XYZ_from_Rec709,
   scaled so that the D65 white (Rec.709 (1, 1, 1)) gives ``AsShotNeutral`` (its
   largest entry 1). ``ColorMatrix`` is the XYZ -> camera matrix written to the
   DNG as ColorMatrix1 with CalibrationIlluminant1 = 21 (D65), so a DNG reader
   that inverts it and white-balances by AsShotNeutral recovers the Rec.709
   radiance times the exposure exactly (up to the mosaic's sampling).
2. Exposure: the clean normalised signal is

       x = camera_rgb[c] * sensitivity * shutter_s * (iso / 100) / f_number^2 * k_c

   where ``k_c`` is the frame's hidden per-channel miscalibration (1 when
   exact) and ``sensitivity`` is the sensor's normalised signal per unit
   radiance at 1 s, ISO 100, f/1. x = 0 is black and 1 the white level; x is
   clipped below at 0 (light is never negative).
3. Noise, in electrons: the site collects Poisson(x * R / g) electrons, where
   R = white - black(y, x) is the site's range in DN and g the gain in DN per
   electron, g = (R_mean / full_well_e) * iso / base_iso (ISO amplifies). Read
   noise is Gaussian, ``read_noise_e`` before the gain and ``read_noise_dn``
   after it, then the value is rounded to an integer DN:

       dn = clip(round(black + g * Poisson(x R / g) + N(0, s_r^2)), 0, white),
       s_r^2 = (g * read_noise_e)^2 + read_noise_dn^2

   so the normalised value (dn - black) / R has mean x and variance S x + O with

       S = g / R,   O = (s_r^2 + 1/12) / R^2

   (1/12 DN^2 is the rounding; exact once s_r is above ~0.6 DN). This (S, O) is
   written as the DNG NoiseProfile, one pair per colour plane (R, G, B) using the
   mean range of that colour's sites (per-site blacks a few DN apart change S and
   O by ~1e-4 relative).
4. Saturation: dn is clipped at ``white_level``; sites at white are saturated.

Shapes: radiance (H, W, 3) float32 linear Rec.709; mosaics (H, W) (float32
normalised signal, or uint16 DN); binned images (H/2, W/2, 3). H and W are even.
Matrices are computed in float64 on the host and cast to float32.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ..rawio import Metadata, RawImage
from ..poses.cameras import FULL_FRAME_DIAGONAL_MM

_F32 = np.float32
_CHANNEL = {"R": 0, "G": 1, "B": 2}

#: CIE xy of the Rec.709 primaries and the D65 white.
REC709_PRIMARIES_XY = ((0.64, 0.33), (0.30, 0.60), (0.15, 0.06))
D65_XY = (0.3127, 0.3290)
#: An XYZ -> camera ColorMatrix under D65 of a real full-frame sensor (Sony ILCE-7RM3).
SONY_D65_COLOR_MATRIX = ((0.664, -0.1847, -0.0503), (-0.5238, 1.301, 0.2474), (-0.0993, 0.1673, 0.6527))
#: EXIF LightSource code of D65.
ILLUMINANT_D65 = 21


@dataclasses.dataclass(frozen=True)
class Sensor:
    """A raw camera: layout, levels, colour response and noise."""

    make: str = "rawnerf"
    model: str = "SynthCam 14"
    cfa_pattern: str = "RGGB"
    #: (2, 2) DN per site of the CFA tile; a few DN apart, as on many real sensors,
    #: so a pipeline that assumes one black level shows a colour cast.
    black_level: tuple[tuple[float, float], tuple[float, float]] = ((512.0, 510.0), (514.0, 512.0))
    white_level: float = 16383.0
    color_matrix: tuple[tuple[float, float, float], ...] = SONY_D65_COLOR_MATRIX  # XYZ -> camera, D65
    base_iso: float = 100.0
    full_well_e: float = 50000.0  # electrons that reach white at base ISO
    read_noise_e: float = 1.6  # e-, before the ISO gain
    read_noise_dn: float = 2.0  # DN, after the ISO gain
    sensitivity: float = 4.0  # normalised signal per unit radiance at 1 s, ISO 100, f/1
    margins: tuple[int, int, int, int] = (0, 0, 0, 0)  # (top, left, bottom, right) px around the active area
    sensor_width_mm: float = 36.0  # for the EXIF focal length


@dataclasses.dataclass(frozen=True)
class Exposure:
    """One frame's exposure settings; ``miscalibration`` is the hidden true error per channel."""

    shutter_s: float
    iso: float
    f_number: float
    miscalibration: tuple[float, float, float] = (1.0, 1.0, 1.0)  # (R, G, B) multipliers


# --- colour -----------------------------------------------------------------------------------


def xyz_from_rec709_matrix() -> np.ndarray:
    """(3, 3) float64 linear Rec.709 -> CIE XYZ (D65 white at Y = 1), from the primaries."""
    prim = np.array([[x / y, 1.0, (1 - x - y) / y] for x, y in REC709_PRIMARIES_XY]).T
    wx, wy = D65_XY
    white = np.array([wx / wy, 1.0, (1 - wx - wy) / wy])
    return prim * np.linalg.solve(prim, white)[None, :]


def _camera_from_rec709_f64(sensor: Sensor) -> np.ndarray:
    m = np.asarray(sensor.color_matrix, dtype=np.float64) @ xyz_from_rec709_matrix()
    return m / np.max(m @ np.ones(3))


def camera_from_rec709_matrix(sensor: Sensor) -> np.ndarray:
    """(3, 3) float32 linear Rec.709 -> camera RGB; maps (1, 1, 1) to :func:`as_shot_neutral`."""
    return _camera_from_rec709_f64(sensor).astype(_F32)


def rec709_from_camera_matrix(sensor: Sensor) -> np.ndarray:
    """(3, 3) float32 camera RGB -> linear Rec.709 (the inverse; it white-balances implicitly)."""
    return np.linalg.inv(_camera_from_rec709_f64(sensor)).astype(_F32)


def as_shot_neutral(sensor: Sensor) -> np.ndarray:
    """(3,) float32 camera RGB of the D65 white, largest entry 1 (the DNG AsShotNeutral)."""
    return (_camera_from_rec709_f64(sensor) @ np.ones(3)).astype(_F32)


def camera_chromaticities(sensor: Sensor) -> tuple[float, ...]:
    """(xR, yR, xG, yG, xB, yB, xW, yW) of camera RGB, for EXR headers of camera-space images."""
    xyz_from_cam = xyz_from_rec709_matrix() @ np.linalg.inv(_camera_from_rec709_f64(sensor))
    out: list[float] = []
    for col in (*xyz_from_cam.T, xyz_from_cam @ np.ones(3)):
        out += [float(col[0] / col.sum()), float(col[1] / col.sum())]
    return tuple(out)


# --- exposure and mosaic ----------------------------------------------------------------------


def relative_exposure(exposure: Exposure) -> float:
    """shutter_s * (iso / 100) / f_number^2: photographic exposure with ISO gain (s)."""
    return exposure.shutter_s * (exposure.iso / 100.0) / exposure.f_number**2


def exposure_scale(sensor: Sensor, exposure: Exposure) -> float:
    """Normalised signal per unit camera-RGB radiance for ``exposure`` (without miscalibration)."""
    return sensor.sensitivity * relative_exposure(exposure)


def site_channels(cfa_pattern: str) -> np.ndarray:
    """(2, 2) int: the colour index (0 R, 1 G, 2 B) of each site of the tile."""
    return np.array([_CHANNEL[c] for c in cfa_pattern]).reshape(2, 2)


def mosaic_from_radiance(radiance: np.ndarray, sensor: Sensor, channel_scale: Sequence[float]) -> np.ndarray:
    """Clean normalised signal of each mosaic site: the camera-RGB channel the site measures.

    Args:
        radiance: (H, W, 3) float32 linear Rec.709 radiance at each site's centre.
        channel_scale: (3,) normalised signal per unit camera-RGB radiance, per
            channel (``exposure_scale`` times the miscalibration).

    Returns:
        (H, W) float32 clean signal, 0 black, 1 white, clipped below at 0.
    """
    h, w, _ = radiance.shape
    m = _camera_from_rec709_f64(sensor) * np.asarray(channel_scale, dtype=np.float64)[:, None]
    m = m.astype(_F32)
    channels = site_channels(sensor.cfa_pattern)
    out = np.empty((h, w), dtype=_F32)
    for dy in range(2):
        for dx in range(2):
            row = m[channels[dy, dx]]
            site = radiance[dy::2, dx::2]
            out[dy::2, dx::2] = site[..., 0] * row[0] + site[..., 1] * row[1] + site[..., 2] * row[2]
    return np.maximum(out, _F32(0))


def binned_from_mosaic(mosaic: np.ndarray, cfa_pattern: str) -> np.ndarray:
    """(H/2, W/2, 3) float32 binned camera RGB of a float mosaic: R site, mean of G sites, B site.

    The same combination as :func:`rawnerf.rawio.bin_bayer`, without quantising or
    clipping, so applied to the clean signal it gives the noise-free expectation
    of the binned raw (below saturation).
    """
    channels = site_channels(cfa_pattern)
    h2, w2 = mosaic.shape[0] // 2, mosaic.shape[1] // 2
    out = np.zeros((h2, w2, 3), dtype=_F32)
    for dy in range(2):
        for dx in range(2):
            c = channels[dy, dx]
            weight = _F32(0.5) if c == 1 else _F32(1.0)
            out[..., c] += weight * mosaic[dy : 2 * h2 : 2, dx : 2 * w2 : 2]
    return out


# --- noise and digitisation -------------------------------------------------------------------


def _site_range(sensor: Sensor) -> np.ndarray:
    """(2, 2) float64 DN from black to white per site."""
    return sensor.white_level - np.asarray(sensor.black_level, dtype=np.float64)


def dn_per_electron(sensor: Sensor, iso: float) -> float:
    """Conversion gain at ``iso``, DN per electron."""
    return float(np.mean(_site_range(sensor)) / sensor.full_well_e * iso / sensor.base_iso)


def read_noise_variance_dn(sensor: Sensor, iso: float) -> float:
    """Gaussian read-noise variance in DN^2 at ``iso`` (without rounding)."""
    g = dn_per_electron(sensor, iso)
    return (g * sensor.read_noise_e) ** 2 + sensor.read_noise_dn**2


def noise_profile(sensor: Sensor, iso: float) -> tuple[tuple[float, float], ...]:
    """DNG NoiseProfile: ((S, O) for R, G, B): variance of normalised x is S x + O."""
    g = dn_per_electron(sensor, iso)
    var_dn = read_noise_variance_dn(sensor, iso) + 1.0 / 12.0
    ranges = _site_range(sensor)
    channels = site_channels(sensor.cfa_pattern)
    pairs = []
    for c in range(3):
        r = float(np.mean(ranges[channels == c]))
        pairs.append((g / r, var_dn / r**2))
    return tuple(pairs)


def _per_site(values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(2, 2) tile values tiled over an (H, W) mosaic, float32."""
    return np.tile(values.astype(_F32), (shape[0] // 2, shape[1] // 2))


def digitise(signal: np.ndarray, sensor: Sensor, iso: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy raw DN of a clean mosaic: Poisson shot noise, Gaussian read noise, black, rounding, clipping.

    Args:
        signal: (H, W) float32 clean normalised signal (0 black, 1 white).
        iso: sets the gain, hence the shot and read noise.
        rng: the frame's own generator.

    Returns:
        (H, W) uint16 DN in [0, white_level].
    """
    g = dn_per_electron(sensor, iso)
    ranges = _per_site(_site_range(sensor), signal.shape)
    black = _per_site(np.asarray(sensor.black_level), signal.shape)
    # Anything above ~2x white saturates whatever the noise; capping bounds the Poisson means.
    electrons = np.minimum(signal, _F32(2.0)) * ranges / _F32(g)
    counts = rng.poisson(electrons).astype(_F32)
    read = rng.standard_normal(signal.shape, dtype=_F32) * _F32(np.sqrt(read_noise_variance_dn(sensor, iso)))
    dn = black + _F32(g) * counts + read
    return np.clip(np.rint(dn), 0, sensor.white_level).astype(np.uint16)


def digitise_noise_free(signal: np.ndarray, sensor: Sensor) -> np.ndarray:
    """(H, W) uint16 DN of a clean mosaic without noise: black + x * range, rounded and clipped."""
    ranges = _per_site(_site_range(sensor), signal.shape)
    black = _per_site(np.asarray(sensor.black_level), signal.shape)
    dn = black + np.minimum(signal, _F32(2.0)) * ranges
    return np.clip(np.rint(dn), 0, sensor.white_level).astype(np.uint16)


def focal_length_mm(sensor: Sensor, fx_px: float, width_px: int) -> float:
    """The lens focal length (mm) that gives ``fx_px`` on this sensor's width."""
    return float(fx_px * sensor.sensor_width_mm / width_px)


def frame_metadata(sensor: Sensor, exposure: Exposure, focal_mm: float, image_size: tuple[int, int] | None = None) -> Metadata:
    """The metadata written with a frame: nominal exposure (never the miscalibration), colour, noise.

    ``image_size``: the mosaic's (width, height) in pixels, for the focal-plane
    resolution and the 35 mm equivalent focal length (as a camera writes them).
    """
    focal_plane = f35 = None
    if image_size is not None:
        w, h = image_size
        focal_plane = w / sensor.sensor_width_mm
        diagonal_mm = sensor.sensor_width_mm * (1.0 + (h / w) ** 2) ** 0.5
        f35 = float(round(focal_mm * FULL_FRAME_DIAGONAL_MM / diagonal_mm))
    return Metadata(
        make=sensor.make,
        model=sensor.model,
        unique_camera_model=f"{sensor.make} {sensor.model}",
        exposure_time_s=float(exposure.shutter_s),
        iso=float(exposure.iso),
        f_number=float(exposure.f_number),
        focal_length_mm=float(focal_mm),
        focal_plane_px_per_mm=focal_plane,
        focal_length_35mm=f35,
        orientation=1,
        baseline_exposure=0.0,
        as_shot_neutral=as_shot_neutral(sensor),
        color_matrix_1=np.asarray(sensor.color_matrix, dtype=_F32),
        calibration_illuminant_1=ILLUMINANT_D65,
        noise_profile=noise_profile(sensor, exposure.iso),
        matrix_source="dng",
        is_dng=True,
    )


def raw_image_from_dn(dn: np.ndarray, sensor: Sensor, metadata: Metadata) -> RawImage:
    """Wraps an (H, W) uint16 active-area mosaic as a :class:`~rawnerf.rawio.RawImage` for writing."""
    return RawImage(
        cfa=dn,
        cfa_pattern=sensor.cfa_pattern,
        black_level=np.asarray(sensor.black_level, dtype=_F32),
        white_level=float(sensor.white_level),
        metadata=metadata,
    )
