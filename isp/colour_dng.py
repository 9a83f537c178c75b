"""DNG colour maths: from a camera's colour tags to one camera -> linear Rec.709 transform.

This is the host side of the develop: small (3, 3) matrices, computed once per
image in float64 and handed to the pixel stages as float32. It follows the DNG
specification (1.4+, chapter 6, "Mapping Camera Color Space to CIE XYZ Space"),
which is what Adobe's converters do and what LibRaw does not:

1. **The white.** A white balance is a *camera neutral* ``n``: the (3,) camera RGB
   that a neutral surface records (AsShotNeutral, or one derived from a daylight,
   gray-world or user choice). Its CIE xy chromaticity comes from the fixed-point
   iteration of the spec: guess xy, build XYZ -> camera for that xy (step 2),
   map ``n`` back to XYZ, take its xy, repeat until it stops moving.
2. **Interpolation.** A profile holds up to two calibrations (ColorMatrix,
   CameraCalibration, ForwardMatrix for CalibrationIlluminant1 and 2). Each pair is
   blended linearly in *inverse* correlated colour temperature (mired) of the
   white, clamped at the two ends, whichever order the illuminants are stored in
   (some cameras put D65 first, many DNGs carry only one matrix); the white's CCT
   comes from Robertson's (1968) method, as in the DNG SDK (:func:`xy_to_cct`):

       w = (1/T - 1/T2) / (1/T1 - 1/T2),  clamped to [0, 1],   M = w M1 + (1 - w) M2

   and XYZ -> camera = AnalogBalance . CameraCalibration(T) . ColorMatrix(T).
3. **Camera -> XYZ(D50).** With a ForwardMatrix (which maps *white-balanced*
   camera RGB to XYZ D50) the spec's path is
   ``FM(T) . diag(1 / r) . (AB . CC(T))^-1`` where ``r = (AB . CC(T))^-1 n`` is the
   reference neutral; without one it is the inverse of XYZ -> camera followed by a
   Bradford adaptation from the white to D50.
4. **Output space.** XYZ(D50) -> XYZ(D65) by Bradford, then -> linear Rec.709/sRGB
   primaries (IEC 61966-2-1).

The result is split into the two things the pixel pipeline applies
(:class:`ColourTransform`): per-channel white-balance gains ``g`` (``g ~ 1 / n``,
scaled so the smallest gain is 1, so a raw value at the clipping point stays at
or above 1 in every channel after white balance) and the matrix from
white-balanced camera RGB to linear Rec.709, scaled so that (1, 1, 1) maps to
(1, 1, 1): a neutral surface at the sensor's clipping point comes out as display
white, which is also LibRaw's convention. The absolute scale of ColorMatrix is
therefore irrelevant here (the DNG SDK renormalises it too); exposure is a
separate stage.

The shortcut of the RawNeRF reference code (ColorMatrix2 only, assumed to be D65,
white balance as a diagonal in camera space) agrees with this only for a white
near D65 and a D65 ColorMatrix2; LibRaw's ``postprocess`` makes the same
assumptions (D65 matrix, diagonal white balance in camera space, no
ForwardMatrix). :func:`colour_transform_from_matrix` takes such a matrix when a
caller wants to reproduce it.

Conventions: matrices are (3, 3) with rows as output channels, applied as
``out = M @ v``; ``xy`` is CIE 1931 2-degree chromaticity; CCTs are kelvin.
The CCT is colour-science's Robertson (1968), the method of the DNG SDK and of
colour-hdri, so the interpolated matrices are colour-hdri's. colour is imported
on the first :func:`xy_to_cct` call, not with this module: with matplotlib
installed the import takes 1.5-2 s, which a ``--help``, an EXR develop or a
profile with one calibration (every LibRaw-matrix raw) should not pay; so a
:class:`ColourTransform` carries ``cct_k`` only when the CCT chose between two
calibrations. The other small pieces (Bradford, the sRGB primary matrix, the
DNG illuminant temperatures) are written here and tested against colour and
colour-hdri as oracles.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..rawio import Metadata, RawnerfError

#: CIE xy of the DNG profile connection space white (D50) and of sRGB's white (D65).
D50_XY = (0.3457, 0.3585)
D65_XY = (0.3127, 0.3290)

#: Rec.709 / sRGB primaries (IEC 61966-2-1): CIE xy of R, G, B.
REC709_PRIMARIES_XY = ((0.64, 0.33), (0.30, 0.60), (0.15, 0.06))
#: Bradford's cone response matrix (Lam 1985), XYZ -> sharpened LMS.
BRADFORD = ((0.8951, 0.2664, -0.1614), (-0.7502, 1.7135, 0.0367), (0.0389, -0.0685, 1.0296))
#: Correlated colour temperature (K) of the EXIF LightSource codes, as the DNG SDK
#: assigns them (fluorescent ranges by their middle).
LIGHT_SOURCE_CCT = {
    1: 5500.0,  # daylight
    2: 4200.0,  # fluorescent
    3: 2850.0,  # tungsten
    4: 5500.0,  # flash
    9: 5500.0,  # fine weather
    10: 6500.0,  # cloudy
    11: 7500.0,  # shade
    12: 6400.0,  # daylight fluorescent, 5700-7100 K
    13: 5000.0,  # day white fluorescent, 4600-5400 K
    14: 4200.0,  # cool white fluorescent, 3900-4500 K
    15: 3450.0,  # white fluorescent, 3200-3700 K
    16: 2925.0,  # warm white fluorescent, 2600-3250 K
    17: 2850.0,  # standard light A
    18: 5500.0,  # standard light B
    19: 6500.0,  # standard light C
    20: 5500.0,  # D55
    21: 6500.0,  # D65
    22: 7500.0,  # D75
    23: 5000.0,  # D50
    24: 3200.0,  # ISO studio tungsten
}

#: Largest condition number accepted for a colour matrix that has to be inverted.
_MAX_CONDITION = 1e7
_FIXED_POINT_PASSES = 30
_FIXED_POINT_TOLERANCE = 1e-7


@dataclasses.dataclass(frozen=True, eq=False)
class ColourTransform:
    """What the pixel stages apply to camera RGB, computed once per image.

    Attributes:
        wb_gains: (3,) float32 white-balance multipliers for camera R, G, B; the
            smallest is 1.
        rec709_from_camera: (3, 3) float32, white-balanced camera RGB -> linear
            Rec.709 (sRGB primaries, D65 white); maps (1, 1, 1) to (1, 1, 1).
        white_xy: CIE xy of the white the transform adapts to D65, None if unknown.
        cct_k: correlated colour temperature of that white in kelvin, when it chose between two
            calibrations (None otherwise: with one it is not computed).
        method: how the matrix was obtained: "forward-matrix", "color-matrix"
            (DNG spec paths), "given" (a caller's matrix) or "identity".
        white_balance: which white was used and where it came from, for people.
    """

    wb_gains: np.ndarray
    rec709_from_camera: np.ndarray
    white_xy: tuple[float, float] | None = None
    cct_k: float | None = None
    method: str = "given"
    white_balance: str = ""

    def __post_init__(self) -> None:
        # Own read-only copies: the record is frozen, so are its arrays.
        gains = np.array(self.wb_gains, dtype=np.float32).reshape(3)
        matrix = np.array(self.rec709_from_camera, dtype=np.float32).reshape(3, 3)
        if not (np.all(np.isfinite(gains)) and np.all(gains > 0)):
            raise RawnerfError(None, f"white-balance gains {gains.tolist()} must be finite and positive")
        if not np.all(np.isfinite(matrix)):
            raise RawnerfError(None, "colour matrix holds NaN or Inf values")
        gains.setflags(write=False)
        matrix.setflags(write=False)
        object.__setattr__(self, "wb_gains", gains)
        object.__setattr__(self, "rec709_from_camera", matrix)

    @classmethod
    def identity(cls) -> ColourTransform:
        """No white balance and no matrix: for pixels that are linear Rec.709 already (EXR inputs, renders)."""
        return cls(np.ones(3, np.float32), np.eye(3, dtype=np.float32), method="identity", white_balance="none")

    def rec709_from_raw_camera(self) -> np.ndarray:
        """(3, 3) float32: un-balanced camera RGB -> linear Rec.709 (gains folded into the matrix)."""
        return (self.rec709_from_camera.astype(np.float64) * self.wb_gains.astype(np.float64)[None, :]).astype(
            np.float32
        )

    def describe(self) -> dict[str, Any]:
        """JSON-ready summary (for EXR headers, logs and bench reports)."""
        return {
            "method": self.method,
            "white_balance": self.white_balance,
            "wb_gains": [round(float(v), 6) for v in self.wb_gains],
            "white_xy": None if self.white_xy is None else [round(float(v), 6) for v in self.white_xy],
            "cct_k": None if self.cct_k is None else round(float(self.cct_k), 1),
            "rec709_from_camera": np.round(self.rec709_from_camera.astype(np.float64), 6).tolist(),
        }


@dataclasses.dataclass(frozen=True, eq=False)
class DngProfile:
    """A camera's colour calibration, float64, validated; absent tags already filled in.

    ``color_matrices`` and ``cct_k`` hold one entry (no interpolation) or two
    (calibration 1 and 2). CameraCalibration defaults to identity, AnalogBalance to
    ones; ``forward_matrices`` is empty when the profile has none.
    """

    color_matrices: tuple[np.ndarray, ...]
    camera_calibrations: tuple[np.ndarray, ...]
    forward_matrices: tuple[np.ndarray, ...]
    cct_k: tuple[float, ...]
    analog_balance: np.ndarray
    source: str


def illuminant_cct(code: int | None) -> float | None:
    """CCT in kelvin of an EXIF LightSource code (21 D65 -> 6500, 17 A -> 2850), None if unknown."""
    return None if code is None else LIGHT_SOURCE_CCT.get(int(code))


def _checked_matrix(m: np.ndarray, name: str, source: str) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise RawnerfError(source, f"{name} must be a finite 3x3 matrix, got {m.tolist()}")
    if not np.isfinite(np.linalg.cond(m)) or np.linalg.cond(m) > _MAX_CONDITION:
        raise RawnerfError(
            source, f"{name} {np.round(m, 4).tolist()} is singular; the file's colour profile is damaged"
        )
    return m


def profile_from_metadata(metadata: Metadata, source: str = "<metadata>") -> DngProfile:
    """Collects and validates the colour tags of ``metadata`` into a :class:`DngProfile`.

    Raises:
        RawnerfError: no ColorMatrix at all, a singular or non-finite matrix, or a
            non-positive AnalogBalance; the message names ``source``.
    """
    m = metadata
    pairs = [
        (m.color_matrix_1, m.camera_calibration_1, m.forward_matrix_1, m.calibration_illuminant_1, "1"),
        (m.color_matrix_2, m.camera_calibration_2, m.forward_matrix_2, m.calibration_illuminant_2, "2"),
    ]
    present = [p for p in pairs if p[0] is not None]
    if not present:
        raise RawnerfError(
            source,
            "no colour matrix (not a DNG with ColorMatrix tags, and a camera LibRaw's table does not know); "
            "convert it to DNG (e.g. Adobe DNG Converter) to develop it",
        )
    ccts = [illuminant_cct(p[3]) for p in present]
    if len(present) == 2 and (None in ccts or ccts[0] == ccts[1]):
        # Two calibrations without two distinct known temperatures cannot be
        # interpolated; the spec's fallback is the first one.
        present, ccts = present[:1], ccts[:1]
    cms = tuple(_checked_matrix(p[0], f"ColorMatrix{p[4]}", source) for p in present)
    ccs = tuple(
        np.eye(3) if p[1] is None else _checked_matrix(p[1], f"CameraCalibration{p[4]}", source) for p in present
    )
    fms_given = [p[2] for p in present]
    if all(f is not None for f in fms_given):
        fms = tuple(_checked_matrix(f, f"ForwardMatrix{p[4]}", source) for f, p in zip(fms_given, present))
    elif any(f is not None for f in fms_given):
        # One ForwardMatrix for two calibrations: use it alone (no interpolation).
        fm, p = next((f, p) for f, p in zip(fms_given, present) if f is not None)
        fms = (_checked_matrix(fm, f"ForwardMatrix{p[4]}", source),) * len(present)
    else:
        fms = ()
    ab = np.ones(3) if m.analog_balance is None else np.asarray(m.analog_balance, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(ab)) and np.all(ab > 0)):
        raise RawnerfError(source, f"AnalogBalance {ab.tolist()} must be finite and positive")
    return DngProfile(
        color_matrices=cms,
        camera_calibrations=ccs,
        forward_matrices=fms,
        cct_k=tuple(c if c is not None else 6500.0 for c in ccts),
        analog_balance=ab,
        source=source,
    )


def xy_to_uv(xy: np.ndarray) -> tuple[float, float]:
    """CIE 1931 xy -> CIE 1960 UCS uv."""
    x, y = float(xy[0]), float(xy[1])
    d = -2.0 * x + 12.0 * y + 3.0
    return 4.0 * x / d, 6.0 * y / d


def xy_to_cct(xy: np.ndarray) -> float:
    """Correlated colour temperature (K) of CIE xy by Robertson's (1968) method (colour-science's).

    Robertson interpolates between the 31 tabulated isotemperature lines of
    0-600 mired in CIE 1960 uv, so the answer always lies in [1667, 100000] K (a
    white redder or bluer than the table gets the table's end). Measured against
    the exact CCT (uv of colour's ``CCT_to_uv_Ohno2013`` at a given CCT and Duv,
    every 1 K over 2000-10000 K): at most 0.049 mired off on the Planckian locus
    and 0.058 mired at |Duv| <= 0.01, which moves the weight of an A/D65
    calibration pair (197 mired apart) by 3e-4 at most.

    Args:
        xy: (2,) CIE 1931 xy of the white.
    """
    from colour.temperature import uv_to_CCT_Robertson1968  # here, not at module import: see the module notes

    cct_k, _duv = uv_to_CCT_Robertson1968(np.array(xy_to_uv(xy)))
    return float(cct_k)


def calibration_weight(cct_k: float, cct_1: float, cct_2: float) -> float:
    """Weight of calibration 1 for a white of ``cct_k``: linear in mired, clamped to [0, 1]."""
    # Far off the Planckian locus Robertson's CCT can be non-finite or negative: treat as
    # infinitely blue (0 mired), which the clamp then sends to the bluer calibration.
    mired = 1e6 / cct_k if np.isfinite(cct_k) and cct_k > 0 else 0.0
    w = (mired - 1e6 / cct_2) / (1e6 / cct_1 - 1e6 / cct_2)
    return float(np.clip(w, 0.0, 1.0))


def _blend(matrices: tuple[np.ndarray, ...], weight: float) -> np.ndarray:
    if len(matrices) == 1:
        return matrices[0]
    return weight * matrices[0] + (1.0 - weight) * matrices[1]


def _weight(profile: DngProfile, xy: np.ndarray) -> float:
    if len(profile.cct_k) == 1:
        return 1.0
    return calibration_weight(xy_to_cct(xy), profile.cct_k[0], profile.cct_k[1])


def camera_from_xyz(profile: DngProfile, xy: np.ndarray) -> np.ndarray:
    """(3, 3) float64 XYZ -> camera RGB for a white of chromaticity ``xy``: AB . CC(T) . CM(T)."""
    w = _weight(profile, xy)
    return np.diag(profile.analog_balance) @ _blend(profile.camera_calibrations, w) @ _blend(profile.color_matrices, w)


def xy_to_xyz(xy: np.ndarray) -> np.ndarray:
    """CIE xy -> XYZ with Y = 1."""
    x, y = float(xy[0]), float(xy[1])
    return np.array([x / y, 1.0, (1.0 - x - y) / y])


def _checked_neutral(neutral: np.ndarray, source: str) -> np.ndarray:
    n = np.asarray(neutral, dtype=np.float64).reshape(-1)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or np.any(n <= 0):
        raise RawnerfError(
            source,
            f"white-balance neutral {np.asarray(neutral).tolist()} must be 3 finite positive values "
            "(a zero or negative channel cannot be balanced)",
        )
    return n


def white_xy_from_neutral(profile: DngProfile, neutral: np.ndarray) -> np.ndarray:
    """CIE xy of the white whose camera RGB is ``neutral``: the DNG spec's fixed-point iteration.

    Args:
        neutral: (3,) camera RGB of a neutral surface, all positive.

    Raises:
        RawnerfError: the neutral has a non-positive channel, or maps outside the
            chromaticity diagram (it is not a colour this camera can see as white).
    """
    n = _checked_neutral(neutral, profile.source)
    xy = np.array(D50_XY)
    previous = xy
    for _ in range(_FIXED_POINT_PASSES):
        xyz = np.linalg.solve(camera_from_xyz(profile, xy), n)
        total = float(np.sum(xyz))
        if not np.isfinite(total) or total <= 0 or np.any(xyz[:2] / total <= 0):
            raise RawnerfError(
                profile.source, f"white-balance neutral {n.round(5).tolist()} does not correspond to any white"
            )
        previous, xy = xy, xyz[:2] / total
        if float(np.abs(xy - previous).sum()) <= _FIXED_POINT_TOLERANCE:
            return xy
    return 0.5 * (xy + previous)  # the spec's answer when it oscillates


def neutral_from_white_xy(profile: DngProfile, xy: np.ndarray) -> np.ndarray:
    """(3,) float64 camera neutral of a white of chromaticity ``xy``, green = 1."""
    n = camera_from_xyz(profile, np.asarray(xy, dtype=np.float64)) @ xy_to_xyz(xy)
    if not np.all(np.isfinite(n)) or n[1] <= 0:
        raise RawnerfError(profile.source, f"white xy {np.round(xy, 5).tolist()} maps to an unusable neutral {n}")
    return n / n[1]


def bradford(xy_from: tuple[float, float] | np.ndarray, xy_to: tuple[float, float] | np.ndarray) -> np.ndarray:
    """(3, 3) float64 Bradford chromatic adaptation XYZ(white ``xy_from``) -> XYZ(white ``xy_to``).

    Von Kries scaling in Bradford's sharpened cone space: ``B^-1 diag(B w_to / B w_from) B``.
    """
    b = np.array(BRADFORD)
    scale = (b @ xy_to_xyz(np.asarray(xy_to))) / (b @ xy_to_xyz(np.asarray(xy_from)))
    return np.linalg.inv(b) @ np.diag(scale) @ b


def xyz_d50_from_camera(profile: DngProfile, neutral: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, str]:
    """(3, 3) float64 camera RGB -> XYZ(D50) for the white (``neutral``, ``xy``), and the path taken.

    ForwardMatrix when the profile has one ("forward-matrix"), else the inverse of
    XYZ -> camera with a Bradford adaptation to D50 ("color-matrix").
    """
    w = _weight(profile, xy)
    if profile.forward_matrices:
        ab_cc = np.diag(profile.analog_balance) @ _blend(profile.camera_calibrations, w)
        ab_cc_inv = np.linalg.inv(ab_cc)
        reference_neutral = ab_cc_inv @ np.asarray(neutral, dtype=np.float64)
        fm = _blend(profile.forward_matrices, w)
        # The spec requires FM (1, 1, 1) = D50; rescale rows so rounding in the tags cannot tint whites.
        fm = np.diag(xy_to_xyz(np.array(D50_XY)) / (fm @ np.ones(3))) @ fm
        return fm @ np.diag(1.0 / reference_neutral) @ ab_cc_inv, "forward-matrix"
    camera_from = camera_from_xyz(profile, xy)
    return bradford(xy, D50_XY) @ np.linalg.inv(camera_from), "color-matrix"


def xyz_from_primaries(primaries_xy: np.ndarray, white_xy: np.ndarray) -> np.ndarray:
    """(3, 3) float64 RGB -> XYZ of an RGB space given by its primaries' and white's CIE xy.

    The columns are the primaries' XYZ, scaled so that RGB (1, 1, 1) is the white with Y = 1.

    Args:
        primaries_xy: (3, 2) xy of R, G, B.
        white_xy: (2,) xy of the white.
    """
    primaries = np.array([xy_to_xyz(np.asarray(p, dtype=np.float64)) for p in primaries_xy]).T
    weights = np.linalg.solve(primaries, xy_to_xyz(np.asarray(white_xy, dtype=np.float64)))
    return primaries * weights[None, :]


def xyz_from_rec709() -> np.ndarray:
    """(3, 3) float64 linear Rec.709 -> XYZ (D65), from the primaries and white (so D65 -> (1, 1, 1) exactly).

    IEC 61966-2-1 also tabulates this matrix to 4 decimals; derived here instead,
    because the rounded table maps D65 to a white off by 2.6e-4.
    """
    return xyz_from_primaries(np.array(REC709_PRIMARIES_XY), np.array(D65_XY))


def rec709_from_rgb_space(chromaticities: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """(3, 3) float64 linear RGB of the given space -> linear Rec.709 (D65), Bradford adapted.

    Args:
        chromaticities: (8,) xR, yR, xG, yG, xB, yB, xW, yW (an EXR's ``chromaticities``).
    """
    c = np.asarray(chromaticities, dtype=np.float64).reshape(-1)
    # Primaries may be imaginary (ACES AP0 has a negative blue y), but not on y = 0.
    if c.shape != (8,) or not np.all(np.isfinite(c)) or np.any(np.abs(c[1:6:2]) < 1e-9) or c[7] <= 0:
        raise RawnerfError(None, f"chromaticities {c.tolist()} are not 8 finite values with non-zero y")
    xyz = xyz_from_primaries(c[:6].reshape(3, 2), c[6:])
    return np.linalg.inv(xyz_from_rec709()) @ bradford(c[6:], D65_XY) @ xyz


def rec709_from_xyz_d50() -> np.ndarray:
    """(3, 3) float64 XYZ(D50) -> linear Rec.709/sRGB RGB (D65 white), Bradford adapted."""
    return np.linalg.inv(xyz_from_rec709()) @ bradford(D50_XY, D65_XY)


def _split_gains(rec709_from_raw: np.ndarray, neutral: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw camera -> Rec.709 matrix = M . diag(g): gains (min 1) and M with M (1, 1, 1) = (1, 1, 1)."""
    n = np.asarray(neutral, dtype=np.float64)
    gains = n.max() / n
    white = rec709_from_raw @ (n / n.max())
    scale = float(np.mean(white))
    if not np.isfinite(scale) or scale <= 0 or np.max(np.abs(white / scale - 1.0)) > 1e-3:
        raise RawnerfError(source, f"colour transform does not map the white to neutral grey (got {white})")
    return gains, (rec709_from_raw @ np.diag(1.0 / gains)) / scale


def colour_transform_from_neutral(
    metadata: Metadata, neutral: np.ndarray, *, white_balance: str = "", source: str = "<metadata>"
) -> ColourTransform:
    """The DNG-spec :class:`ColourTransform` of ``metadata``'s camera for a white of camera RGB ``neutral``.

    Args:
        metadata: the capture's colour tags (ColorMatrix1/2, CalibrationIlluminant1/2,
            CameraCalibration1/2, ForwardMatrix1/2, AnalogBalance).
        neutral: (3,) camera RGB of a neutral surface (AsShotNeutral or a chosen white).
        white_balance: description of where the white came from (kept in the record).
        source: the file the metadata came from, for error messages.

    Raises:
        RawnerfError: missing or singular matrices, a neutral with a zero or
            negative channel, or one that no white maps to.
    """
    profile = profile_from_metadata(metadata, source)
    n = _checked_neutral(neutral, source)
    xy = white_xy_from_neutral(profile, n)
    xyz_from_camera, method = xyz_d50_from_camera(profile, n, xy)
    rec709_from_raw = rec709_from_xyz_d50() @ xyz_from_camera
    gains, matrix = _split_gains(rec709_from_raw, n, source)
    return ColourTransform(
        wb_gains=gains.astype(np.float32),
        rec709_from_camera=matrix.astype(np.float32),
        white_xy=(float(xy[0]), float(xy[1])),
        # The CCT only decides the matrix between two calibrations; with one it is not needed,
        # and a single-calibration develop does not pay colour's import for a number it ignores.
        cct_k=xy_to_cct(xy) if len(profile.cct_k) > 1 else None,
        method=method,
        white_balance=white_balance,
    )


def colour_transform_from_matrix(
    rec709_from_camera: np.ndarray, neutral: np.ndarray, *, white_balance: str = "", source: str = "<matrix>"
) -> ColourTransform:
    """A :class:`ColourTransform` from a caller's matrix, applied after a diagonal white balance.

    For reproducing other converters (LibRaw's ``rgb_cam``, the RawNeRF shortcut):
    gains are ``1 / neutral`` scaled to a smallest gain of 1 and the matrix is
    rescaled so that (1, 1, 1) maps to (1, 1, 1) (rows summing to 1).

    Args:
        rec709_from_camera: (3, 3) white-balanced camera RGB -> linear Rec.709.
        neutral: (3,) camera RGB of the white, all positive.
    """
    n = _checked_neutral(neutral, source)
    m = _checked_matrix(rec709_from_camera, "colour matrix", source)
    row_sums = m @ np.ones(3)
    if np.any(np.abs(row_sums) < 1e-6):
        raise RawnerfError(source, f"colour matrix rows sum to {row_sums.tolist()}; it cannot map white to white")
    return ColourTransform(
        wb_gains=(n.max() / n).astype(np.float32),
        rec709_from_camera=(m / row_sums[:, None]).astype(np.float32),
        method="given",
        white_balance=white_balance,
    )


def daylight_neutral(metadata: Metadata, source: str = "<metadata>") -> np.ndarray:
    """(3,) float64 camera neutral of CIE D65 daylight, green = 1 (ColorMatrix interpolated at D65)."""
    return neutral_from_white_xy(profile_from_metadata(metadata, source), np.array(D65_XY))


def as_shot_neutral(metadata: Metadata, source: str = "<metadata>") -> np.ndarray | None:
    """(3,) float64 camera neutral the camera chose: AsShotNeutral, else from AsShotWhiteXY; None if neither."""
    if metadata.as_shot_neutral is not None:
        return _checked_neutral(metadata.as_shot_neutral, source)
    if metadata.as_shot_white_xy is not None:
        xy = np.asarray(metadata.as_shot_white_xy, dtype=np.float64)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)) or np.any(xy <= 0) or xy.sum() >= 1:
            raise RawnerfError(source, f"AsShotWhiteXY {xy.tolist()} is not a chromaticity")
        return neutral_from_white_xy(profile_from_metadata(metadata, source), xy)
    return None
