"""DNG tags: what rawnerf reads from a DNG's IFDs with tifffile, and why.

A DNG is a TIFF file. LibRaw (through rawpy) decodes its pixels and reports the
CFA layout and levels, but it ignores the colour tags (``rgb_xyz_matrix`` is a
built-in table looked up by camera model), so every tag that the develop needs is
read here, straight from the file, with tifffile.

Tags read from IFD0 (the DNG spec puts the colour tags there, whichever IFD holds
the raw pixels):

=================================  =====  =========================================
tag                                code   meaning
=================================  =====  =========================================
Make, Model                        271/2  camera maker and model (ASCII)
Orientation                        274    EXIF orientation 1..8 of the stored pixels
DNGVersion                         50706  present in every DNG; marks the file as one
UniqueCameraModel                  50708  model name used to match colour profiles
ColorMatrix1, ColorMatrix2         50721  XYZ -> reference camera space, (3, 3), for
                                   50722  CalibrationIlluminant1/2
CameraCalibration1, 2              50723  per-unit camera calibration, (3, 3), applied
                                   50724  on top of ColorMatrix (identity if absent)
AnalogBalance                      50727  analog gains applied before digitising, (3,)
AsShotNeutral                      50728  the white's camera RGB, (3,), <= 1
AsShotWhiteXY                      50729  the white as CIE xy, when no neutral is given
BaselineExposure                   50730  EV to add for a "normal" exposure
CalibrationIlluminant1, 2          50778  EXIF LightSource codes (17 std A, 21 D65 ...)
                                   50779
ForwardMatrix1, ForwardMatrix2     50964  white-balanced camera -> XYZ(D50), (3, 3)
                                   50965
NoiseProfile                       51041  per plane (scale S, offset O): the noise
                                          variance of a normalised signal x is S x + O
ExifIFD -> ExposureTime, FNumber,  34665  shutter (s), f-number, ISO, focal length
ISOSpeedRatings, FocalLength              (mm), in the EXIF sub-IFD
=================================  =====  =========================================

Tags read from the raw IFD (``NewSubfileType`` 0, in IFD0 or a SubIFD), only to
refuse what LibRaw cannot decode before it allocates anything:

- ``Compression`` (259): 52546 is JPEG XL, which the LibRaw in the rawpy wheel
  cannot decode.
- ``PhotometricInterpretation`` (262): 32803 is a CFA mosaic (what rawnerf wants),
  34892 is LinearRaw (already demosaiced).
- ``ImageWidth``/``ImageLength`` (256/257): checked against a pixel limit.

and the layout, which is taken from the tags rather than from LibRaw because
LibRaw rounds an odd ``ActiveArea`` origin up to even (losing a row or column) and
then applies the black-level pattern from the wrong origin:

- ``ActiveArea`` (50829): (top, left, bottom, right) of the image area.
- ``CFARepeatPatternDim``/``CFAPattern`` (33421/33422): the tile, with its origin
  at the top-left of the active area.
- ``BlackLevelRepeatDim``/``BlackLevel`` (50713/50714): black per site of the
  repeat pattern (1x1 or 2x2), origin at the active area too;
  ``BlackLevelDeltaH``/``BlackLevelDeltaV`` (50715/50716), per-column and per-row
  offsets, are folded into the 2x2 pattern by their mean per column/row parity.
- ``WhiteLevel`` (50717).

Rationals come from tifffile as flat (numerator, denominator) pairs; they are
turned into float32 here. Matrices are (3, 3) float32, rows are output channels.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import RawnerfError

COMPRESSION_JPEG_XL = 52546
PHOTOMETRIC_CFA = 32803
PHOTOMETRIC_LINEAR_RAW = 34892


@dataclasses.dataclass(frozen=True, eq=False)
class DngTags:
    """The DNG tags of one file, decoded; None where the tag is absent."""

    make: str | None = None
    model: str | None = None
    unique_camera_model: str | None = None
    orientation: int | None = None
    color_matrix_1: np.ndarray | None = None  # (3, 3) float32, XYZ -> camera
    color_matrix_2: np.ndarray | None = None
    camera_calibration_1: np.ndarray | None = None  # (3, 3) float32
    camera_calibration_2: np.ndarray | None = None
    forward_matrix_1: np.ndarray | None = None  # (3, 3) float32, camera -> XYZ(D50)
    forward_matrix_2: np.ndarray | None = None
    calibration_illuminant_1: int | None = None
    calibration_illuminant_2: int | None = None
    analog_balance: np.ndarray | None = None  # (3,) float32
    as_shot_neutral: np.ndarray | None = None  # (3,) float32
    as_shot_white_xy: np.ndarray | None = None  # (2,) float32
    baseline_exposure: float | None = None  # EV
    noise_profile: tuple[tuple[float, float], ...] | None = None
    exposure_time_s: float | None = None
    f_number: float | None = None
    iso: float | None = None
    focal_length_mm: float | None = None
    raw_compression: int | None = None
    raw_photometric: int | None = None
    raw_width: int | None = None
    raw_height: int | None = None
    is_dng: bool = True
    active_area: tuple[int, int, int, int] | None = None  # top, left, bottom, right
    cfa_pattern: str | None = None  # e.g. "RGGB", at the active area's origin
    black_level: np.ndarray | None = None  # (2, 2) float32 DN per site
    white_level: float | None = None


def _rationals(value: Any) -> np.ndarray:
    """Flat (num, den, num, den, ...) or plain numbers -> float32 values."""
    arr = np.asarray(value, dtype=np.float64).ravel()
    return arr.astype(np.float32)


def _rational_pairs(value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.size % 2:
        raise ValueError("odd number of rational components")
    num, den = arr[0::2], arr[1::2]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den != 0, num / np.where(den == 0, 1, den), np.nan)
    return out.astype(np.float32)


def _tag_numbers(tag: Any) -> np.ndarray:
    """A tag's numeric value as float32, decoding rationals (TIFF types 5, 10)."""
    dtype = int(tag.dtype)
    if dtype in (5, 10):
        return _rational_pairs(tag.value)
    return _rationals(tag.value)


def _matrix(tag: Any, path: str, name: str) -> np.ndarray:
    m = _tag_numbers(tag)
    if m.size != 9 or not np.all(np.isfinite(m)):
        # DNG allows (3, 4) matrices for 4-colour sensors, which are not Bayer RGB.
        raise RawnerfError(path, f"DNG tag {name} has {m.size} finite values, expected a 3x3 matrix")
    return m.reshape(3, 3)


def _vector(tag: Any, path: str, name: str, n: int) -> np.ndarray:
    v = _tag_numbers(tag)
    if v.size != n or not np.all(np.isfinite(v)):
        raise RawnerfError(path, f"DNG tag {name} has {v.size} finite values, expected {n}")
    return v


def _ascii(value: Any) -> str:
    if isinstance(value, bytes):
        value = value.decode("latin-1")
    return str(value).strip("\x00 ").strip()


def _exif_number(exif: Mapping[str, Any], key: str) -> float | None:
    if key not in exif:
        return None
    value = exif[key]
    if isinstance(value, tuple | list):
        if len(value) == 0:
            return None
        if len(value) == 2 and key in ("ExposureTime", "FNumber", "FocalLength"):
            num, den = value
            return float(num) / float(den) if den else None
        value = value[0]
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if np.isfinite(out) and out > 0 else None


def _raw_ifd(tif: Any) -> Any:
    """The IFD that holds the full-resolution raw pixels (NewSubfileType 0)."""
    candidates = []
    for page in tif.pages:
        candidates.append(page)
        candidates.extend(getattr(page, "pages", []) or [])
    for page in candidates:
        subtype = page.tags.get(254)
        if subtype is None or int(subtype.value) == 0:
            return page
    return tif.pages[0]


def read_dng_tags(path: str | os.PathLike[str]) -> DngTags | None:
    """Reads the DNG tags of ``path`` (see the module docstring for the list).

    Other TIFF-based raws (ARW, NEF, CR2, ...) give the IFD0 and EXIF tags that
    apply to them too (make, model, exposure, ISO, f-number, focal length), with
    ``is_dng`` False and no colour or layout tags.

    Returns:
        The tags, or None when the file's TIFF structure cannot be parsed at all
        (LibRaw then judges the file).

    Raises:
        RawnerfError: a DNG whose tags hold garbage.
    """
    import tifffile

    path = os.fspath(path)
    try:
        with tifffile.TiffFile(path) as tif:
            tags = tif.pages[0].tags
            try:
                if 50706 not in tags:
                    return _decode_common(tags)
                return _decode(path, tags, _raw_ifd(tif))
            except RawnerfError:
                raise
            except Exception as exc:  # tifffile raises many types for damaged tags
                raise RawnerfError(path, f"damaged DNG tags ({type(exc).__name__}: {exc})") from None
    except RawnerfError:
        raise
    except Exception:
        return None


def _common_fields(tags: Any) -> dict[str, Any]:
    """IFD0 and EXIF tags that any TIFF-based raw carries."""
    fields: dict[str, Any] = {}
    for code, name in ((271, "make"), (272, "model"), (50708, "unique_camera_model")):
        if (t := tags.get(code)) is not None:
            fields[name] = _ascii(t.value)
    if (t := tags.get(274)) is not None:
        fields["orientation"] = int(t.value)
    exif = tags.get(34665)
    if exif is not None and isinstance(exif.value, Mapping):
        ev = exif.value
        fields["exposure_time_s"] = _exif_number(ev, "ExposureTime")
        fields["f_number"] = _exif_number(ev, "FNumber")
        fields["focal_length_mm"] = _exif_number(ev, "FocalLength")
        iso = _exif_number(ev, "ISOSpeedRatings")
        if iso is None or iso >= 65535:  # a SHORT: larger ISOs live in ISOSpeed
            iso = _exif_number(ev, "ISOSpeed") or _exif_number(ev, "RecommendedExposureIndex") or iso
        fields["iso"] = iso
    return fields


def _decode_common(tags: Any) -> DngTags:
    return DngTags(is_dng=False, **_common_fields(tags))


def _decode(path: str, tags: Any, raw_ifd: Any) -> DngTags:
    def get(code: int) -> Any:
        return tags.get(code)

    fields = _common_fields(tags)
    for code, name in (
        (50721, "color_matrix_1"),
        (50722, "color_matrix_2"),
        (50723, "camera_calibration_1"),
        (50724, "camera_calibration_2"),
        (50964, "forward_matrix_1"),
        (50965, "forward_matrix_2"),
    ):
        if (t := get(code)) is not None:
            fields[name] = _matrix(t, path, name)
    for code, name in ((50778, "calibration_illuminant_1"), (50779, "calibration_illuminant_2")):
        if (t := get(code)) is not None:
            fields[name] = int(np.asarray(t.value).ravel()[0])
    if (t := get(50727)) is not None:
        fields["analog_balance"] = _vector(t, path, "AnalogBalance", 3)
    if (t := get(50728)) is not None:
        neutral = _vector(t, path, "AsShotNeutral", 3)
        if np.any(neutral <= 0):
            raise RawnerfError(path, f"DNG tag AsShotNeutral {neutral.tolist()} has a zero or negative entry")
        fields["as_shot_neutral"] = neutral
    if (t := get(50729)) is not None:
        fields["as_shot_white_xy"] = _vector(t, path, "AsShotWhiteXY", 2)
    if (t := get(50730)) is not None:
        fields["baseline_exposure"] = float(_vector(t, path, "BaselineExposure", 1)[0])
    if (t := get(51041)) is not None:
        v = np.asarray(t.value, dtype=np.float64).ravel()
        if v.size < 2 or v.size % 2 or not np.all(np.isfinite(v)):
            raise RawnerfError(path, f"DNG tag NoiseProfile has {v.size} values, expected (S, O) pairs")
        fields["noise_profile"] = tuple((float(s), float(o)) for s, o in v.reshape(-1, 2))
    rt = raw_ifd.tags
    if (t := rt.get(259)) is not None:
        fields["raw_compression"] = int(t.value)
    if (t := rt.get(262)) is not None:
        fields["raw_photometric"] = int(t.value)
    if (t := rt.get(256)) is not None:
        fields["raw_width"] = int(t.value)
    if (t := rt.get(257)) is not None:
        fields["raw_height"] = int(t.value)
    fields.update(_layout(path, rt))
    return DngTags(**fields)


_CFA_LETTERS = {0: "R", 1: "G", 2: "B"}


def _ints(value: Any) -> list[int]:
    """A tag value (int, tuple or BYTE string) as a list of ints."""
    if isinstance(value, bytes | bytearray):
        return list(value)
    return [int(x) for x in np.asarray(value).ravel()]


def _layout(path: str, rt: Any) -> dict[str, Any]:
    """Active area, CFA tile, black and white levels from the raw IFD's tags."""
    out: dict[str, Any] = {}
    if (t := rt.get(50829)) is not None:
        v = _ints(t.value)
        if len(v) != 4 or v[0] < 0 or v[1] < 0 or v[2] <= v[0] or v[3] <= v[1]:
            raise RawnerfError(path, f"DNG tag ActiveArea {v} is not (top, left, bottom, right)")
        out["active_area"] = tuple(v)
    dim = rt.get(33421)
    pat = rt.get(33422)
    if pat is not None:
        dims = tuple(_ints(dim.value)) if dim is not None else (2, 2)
        values = _ints(pat.value)
        if dims == (2, 2) and len(values) == 4 and all(v in _CFA_LETTERS for v in values):
            out["cfa_pattern"] = "".join(_CFA_LETTERS[v] for v in values)
    if (t := rt.get(50714)) is not None:
        values = _tag_numbers(t)
        rdim = rt.get(50713)
        rep = tuple(_ints(rdim.value)) if rdim is not None else (1, 1)
        if rep == (1, 1) and values.size >= 1:
            black = np.full((2, 2), values[0], dtype=np.float32)
        elif rep == (2, 2) and values.size == 4:
            black = values.reshape(2, 2).astype(np.float32)
        else:
            raise RawnerfError(path, f"DNG BlackLevel with repeat {rep} and {values.size} values is not supported")
        for code, axis in ((50715, 1), (50716, 0)):  # DeltaH: per column, DeltaV: per row
            if (d := rt.get(code)) is not None:
                delta = _tag_numbers(d)
                for parity in (0, 1):
                    part = delta[parity::2]
                    if part.size:
                        if axis == 1:
                            black[:, parity] += np.float32(part.mean())
                        else:
                            black[parity, :] += np.float32(part.mean())
        if not np.all(np.isfinite(black)):
            raise RawnerfError(path, "DNG tag BlackLevel is not finite")
        out["black_level"] = black
    if (t := rt.get(50717)) is not None:
        out["white_level"] = float(np.asarray(t.value).ravel()[0])
    return out
