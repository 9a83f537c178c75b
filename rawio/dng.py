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
ExifIFD -> FocalPlaneXResolution,  41486  sensor pixels per unit along x, the unit
FocalPlaneResolutionUnit,          41488  (2 inch, 3 cm, 4 mm, 5 um), and the 35 mm
FocalLengthIn35mmFilm              41989  equivalent focal length: the focal length
                                          in pixels, held fixed by SfM
=================================  =====  =========================================

Tags read from the raw IFD (``NewSubfileType`` 0, in IFD0 or a SubIFD), only to
refuse what LibRaw cannot decode before it allocates anything:

- ``Compression`` (259): 52546 is JPEG XL, which the LibRaw in the rawpy wheel
  cannot decode.
- ``PhotometricInterpretation`` (262): 32803 is a CFA mosaic (what rawnerf wants),
  34892 is LinearRaw (already demosaiced).
- ``ImageWidth``/``ImageLength`` (256/257): checked against a pixel limit.

- ``BitsPerSample``/``SamplesPerPixel`` (258/277), ``StripOffsets``/``StripByteCounts``
  (273/279) or ``TileOffsets``/``TileByteCounts`` (324/325): where the pixels lie,
  so that a file cut short or with pixel pointers into its own header is refused
  instead of being decoded into zero-filled or shifted garbage (LibRaw does not
  notice). For other TIFF-based raws (ARW, NEF, CR2, ...) the same is read from
  the IFD holding the raw data (the CFA one, else NewSubfileType 0, else the
  largest).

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

Every layout tag is checked strictly (a Bayer ``CFAPattern`` for a 2x2 repeat, a
``BlackLevel`` count matching ``BlackLevelRepeatDim``, levels that are finite,
non-negative and within 16 bits, an ``ActiveArea`` inside the image): a damaged
tag is refused with its name rather than guessed around. So is a DNG in which
tifffile had to skip one of the tags above (a value beyond the end of the file, an
absurd count): decoding without it would silently change the picture.

Rationals come from tifffile as flat (numerator, denominator) pairs; they are
turned into float32 here. Matrices are (3, 3) float32, rows are output channels.
tifffile logs what it skips in a damaged file; those records are kept out of the
program's output while the tags are read (they would print as stray lines).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import threading
from collections.abc import Iterator, Mapping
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
    focal_plane_px_per_mm: float | None = None  # FocalPlaneXResolution over its unit, in mm
    focal_length_35mm: float | None = None
    raw_compression: int | None = None
    raw_photometric: int | None = None
    raw_width: int | None = None
    raw_height: int | None = None
    raw_bits_per_sample: tuple[int, ...] | None = None
    raw_samples_per_pixel: int | None = None
    raw_data: RawData | None = None  # where the raw IFD's pixels lie
    is_dng: bool = True
    active_area: tuple[int, int, int, int] | None = None  # top, left, bottom, right
    cfa_pattern: str | None = None  # e.g. "RGGB", at the active area's origin
    black_level: np.ndarray | None = None  # (2, 2) float32 DN per site
    white_level: float | None = None


@dataclasses.dataclass(frozen=True)
class RawData:
    """Where the raw IFD's pixel data lies, in bytes of the file.

    Attributes:
        start, end: first byte and one past the last byte of its strips or tiles.
        nbytes: sum of the strip or tile byte counts.
        chunks: number of strips or tiles.
        tile_shape: (rows, columns) of a tile, None for strips.
        file_size: bytes in the file.
        header_end: bytes of the TIFF header (8, or 16 for BigTIFF).
        ifd_span: [start, end) of the raw IFD's own entry table.
        head: the first bytes of the largest strip or tile.
    """

    start: int
    end: int
    nbytes: int
    chunks: int
    tile_shape: tuple[int, int] | None
    file_size: int
    header_end: int
    ifd_span: tuple[int, int]
    head: bytes = b""  # the first bytes of the largest strip or tile (a compressed stream's signature)


class _ThreadRecords(logging.Filter):
    """Drops (and keeps) the log records of one thread; other threads' records pass."""

    def __init__(self) -> None:
        super().__init__()
        self.thread = threading.get_ident()
        self.messages: list[str] = []

    def filter(self, record: logging.LogRecord) -> bool:
        if record.thread != self.thread:
            return True
        self.messages.append(record.getMessage())
        return False


@contextlib.contextmanager
def _quiet_tifffile() -> Iterator[list[str]]:
    """Keeps tifffile's log records of this thread (about damaged tags) off stderr while reading."""
    logger = logging.getLogger("tifffile")
    records = _ThreadRecords()
    logger.addFilter(records)
    try:
        yield records.messages
    finally:
        logger.removeFilter(records)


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
        if len(value) == 2 and key in ("ExposureTime", "FNumber", "FocalLength", "FocalPlaneXResolution"):
            num, den = value
            return float(num) / float(den) if den else None
        value = value[0]
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if np.isfinite(out) and out > 0 else None


#: Tags whose loss changes the decode or the colour: a DNG where tifffile had to skip
#: one of them (its value lies beyond the end, its count is absurd) is refused.
_ESSENTIAL_TAGS = {
    256: "ImageWidth", 257: "ImageLength", 258: "BitsPerSample", 259: "Compression", 262: "PhotometricInterpretation",
    273: "StripOffsets", 277: "SamplesPerPixel", 279: "StripByteCounts", 322: "TileWidth", 323: "TileLength",
    324: "TileOffsets", 325: "TileByteCounts", 33421: "CFARepeatPatternDim", 33422: "CFAPattern",
    50713: "BlackLevelRepeatDim", 50714: "BlackLevel", 50715: "BlackLevelDeltaH", 50716: "BlackLevelDeltaV",
    50717: "WhiteLevel", 50721: "ColorMatrix1", 50722: "ColorMatrix2", 50723: "CameraCalibration1",
    50724: "CameraCalibration2", 50727: "AnalogBalance", 50728: "AsShotNeutral", 50729: "AsShotWhiteXY",
    50730: "BaselineExposure", 50778: "CalibrationIlluminant1", 50779: "CalibrationIlluminant2", 50829: "ActiveArea",
    50964: "ForwardMatrix1", 50965: "ForwardMatrix2",
}  # fmt: skip


def _refuse_skipped_tags(path: str, messages: list[str], spans: list[tuple[int, int]]) -> None:
    """Refuses a DNG whose essential tag (in IFD0 or the raw IFD: ``spans``) tifffile logged as unreadable and left out.

    tifffile's records name the entry as ``<tifffile.TiffTag CODE @OFFSET>``.
    """
    import re

    for message in messages:
        for code, at in re.findall(r"TiffTag (\d+) @(\d+)", message):
            if int(code) in _ESSENTIAL_TAGS and any(a <= int(at) < b for a, b in spans):
                why = message.rsplit(">", 1)[-1].strip(" ')\"")
                raise RawnerfError(path, f"damaged DNG tag {_ESSENTIAL_TAGS[int(code)]} ({code}): {why[:120]}")


def _raw_ifd(tif: Any, dng: bool) -> Any:
    """The IFD that holds the full-resolution raw pixels.

    DNG: the first with NewSubfileType 0 (the spec's rule). Other TIFF raws: the
    first with a CFA PhotometricInterpretation, else NewSubfileType 0, else the one
    with the most pixel data.
    """
    candidates = []
    for page in _capped(tif.pages):
        candidates.append(page)
        candidates.extend(_capped(getattr(page, "pages", None)))

    def subtype_zero(page: Any) -> bool:
        subtype = page.tags.get(254)
        return subtype is None or _ints(subtype.value)[:1] == [0]

    if dng:
        return next((p for p in candidates if subtype_zero(p)), tif.pages[0])
    for page in candidates:
        t = page.tags.get(262)
        if t is not None and _ints(t.value)[:1] == [PHOTOMETRIC_CFA]:
            return page
    zero = [p for p in candidates if p.tags.get(254) is not None and subtype_zero(p)]
    if zero:
        return zero[0]
    return max(candidates, key=lambda p: sum(int(c) for c in p.databytecounts))


#: IFD chains longer than this are damaged (a camera file has a handful).
_MAX_IFDS = 64


def _capped(pages: Any) -> list[Any]:
    """The first pages of a tifffile page list, by index: iterating one whose IFD chain loops never ends."""
    if not pages:
        return []
    return [pages[i] for i in range(min(len(pages), _MAX_IFDS))]


def _ifd_span(tif: Any, page: Any) -> tuple[int, int]:
    """[start, end) of ``page``'s entry table, its entry count read from the file (tifffile drops bad entries)."""
    import struct

    tiff, fh = tif.tiff, tif.filehandle
    start = int(page.offset)
    fh.seek(start)
    raw = fh.read(tiff.tagnosize)
    n = struct.unpack(tif.byteorder + tiff.tagnoformat[1:], raw)[0] if len(raw) == tiff.tagnosize else 0
    return start, start + tiff.tagnosize + tiff.tagsize * n + tiff.offsetsize


def _raw_data(tif: Any, page: Any) -> RawData | None:
    """Where ``page``'s pixels lie (None when it declares no strips or tiles, or no byte counts for them)."""
    tags = page.tags
    if not ((273 in tags and 279 in tags) or (324 in tags and 325 in tags)):
        return None  # tifffile would guess missing byte counts; a file without them is damaged
    offsets = [int(v) for v in page.dataoffsets]
    counts = [int(v) for v in page.databytecounts]
    if not offsets or len(offsets) != len(counts):
        return None
    tiled = page.tags.get(322) is not None or page.tags.get(324) is not None
    tile_shape = None
    if tiled:
        tl, tw = page.tags.get(323), page.tags.get(322)
        if tl is not None and tw is not None:
            tile_shape = (_ints(tl.value)[0], _ints(tw.value)[0])
    first = offsets[counts.index(max(counts))] if counts else 0
    fh = tif.filehandle
    head = b""
    if 0 <= first < fh.size:
        fh.seek(first)
        head = fh.read(4)
    return RawData(
        start=min(offsets),
        end=max(o + c for o, c in zip(offsets, counts, strict=True)),
        nbytes=sum(counts),
        chunks=len(offsets),
        tile_shape=tile_shape,
        file_size=int(fh.size),
        header_end=16 if tif.is_bigtiff else 8,
        ifd_span=_ifd_span(tif, page),
        head=head,
    )


def read_dng_tags(path: str | os.PathLike[str]) -> DngTags | None:
    """Reads the DNG tags of ``path`` (see the module docstring for the list).

    Other TIFF-based raws (ARW, NEF, CR2, ...) give the IFD0 and EXIF tags that
    apply to them too (make, model, exposure, ISO, f-number, focal length), with
    ``is_dng`` False and no colour or layout tags.

    Returns:
        The tags.

    Raises:
        RawnerfError: a TIFF structure that cannot be parsed (the file starts like
            a TIFF but is damaged), or a DNG whose tags hold garbage.
    """
    import tifffile

    path = os.fspath(path)
    with _quiet_tifffile() as skipped:
        try:
            with tifffile.TiffFile(path) as tif:
                tags = tif.pages[0].tags
                is_dng = 50706 in tags
                try:
                    raw_ifd = _raw_ifd(tif, is_dng)
                    if not is_dng:
                        return _decode_common(tags, raw_ifd, _raw_data(tif, raw_ifd))
                    # Every IFD is parsed by now: a preview's damaged tags do not matter, these do.
                    _refuse_skipped_tags(path, skipped, [_ifd_span(tif, tif.pages[0]), _ifd_span(tif, raw_ifd)])
                    return _decode(path, tags, raw_ifd, _raw_data(tif, raw_ifd))
                except RawnerfError:
                    raise
                except Exception as exc:  # tifffile raises many types for damaged tags
                    kind = "DNG" if is_dng else "TIFF"
                    raise RawnerfError(path, f"damaged {kind} tags ({type(exc).__name__}: {exc})") from None
        except RawnerfError:
            raise
        except Exception as exc:  # not even IFD0 parses
            raise RawnerfError(path, f"damaged or truncated TIFF structure ({type(exc).__name__}: {exc})") from None


#: FocalPlaneResolutionUnit -> mm per unit (2 inch, 3 cm; 4 mm and 5 um are DNG's additions).
_FOCAL_PLANE_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}


def _focal_plane_px_per_mm(exif: Mapping[str, Any]) -> float | None:
    """Sensor pixels per mm along x from FocalPlaneXResolution and its unit (inches when absent)."""
    res = _exif_number(exif, "FocalPlaneXResolution")
    unit = _exif_number(exif, "FocalPlaneResolutionUnit") or 2.0
    mm = _FOCAL_PLANE_UNIT_MM.get(int(unit))
    return None if res is None or mm is None else res / mm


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
        fields["focal_length_35mm"] = _exif_number(ev, "FocalLengthIn35mmFilm")
        fields["focal_plane_px_per_mm"] = _focal_plane_px_per_mm(ev)
        iso = _exif_number(ev, "ISOSpeedRatings")
        if iso is None or iso >= 65535:  # a SHORT: larger ISOs live in ISOSpeed
            iso = _exif_number(ev, "ISOSpeed") or _exif_number(ev, "RecommendedExposureIndex") or iso
        fields["iso"] = iso
    return fields


def _structure_fields(rt: Any, raw_data: RawData | None) -> dict[str, Any]:
    """The raw IFD's compression, photometric, size, sample layout and data location."""
    fields: dict[str, Any] = {"raw_data": raw_data}
    for code, name in ((259, "raw_compression"), (262, "raw_photometric"), (256, "raw_width"), (257, "raw_height"),
                       (277, "raw_samples_per_pixel")):  # fmt: skip
        if (t := rt.get(code)) is not None:
            values = _ints(t.value)
            if len(values) != 1:
                raise RawnerfError(None, f"tag {code} has {len(values)} values, expected 1")
            fields[name] = values[0]
    if (t := rt.get(258)) is not None:
        fields["raw_bits_per_sample"] = tuple(_ints(t.value))
    return fields


def _decode_common(tags: Any, raw_ifd: Any, raw_data: RawData | None) -> DngTags:
    fields = _common_fields(tags)
    try:
        fields.update(_structure_fields(raw_ifd.tags, raw_data))
    except RawnerfError:
        fields["raw_data"] = raw_data  # odd sizes in a maker's IFD: LibRaw judges them
    return DngTags(is_dng=False, **fields)


def _decode(path: str, tags: Any, raw_ifd: Any, raw_data: RawData | None) -> DngTags:
    def get(code: int) -> Any:
        return tags.get(code)

    fields = _common_fields(tags)
    for code, name, tag_name in (
        (50721, "color_matrix_1", "ColorMatrix1"),
        (50722, "color_matrix_2", "ColorMatrix2"),
        (50723, "camera_calibration_1", "CameraCalibration1"),
        (50724, "camera_calibration_2", "CameraCalibration2"),
        (50964, "forward_matrix_1", "ForwardMatrix1"),
        (50965, "forward_matrix_2", "ForwardMatrix2"),
    ):
        if (t := get(code)) is not None:
            fields[name] = _matrix(t, path, tag_name)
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
    try:
        fields.update(_structure_fields(rt, raw_data))
    except RawnerfError as exc:
        raise RawnerfError(path, f"DNG raw IFD: {exc.reason}") from None
    if fields.get("raw_photometric") == PHOTOMETRIC_CFA:
        fields.update(_layout(path, rt))
    return DngTags(**fields)


_CFA_LETTERS = {0: "R", 1: "G", 2: "B"}


def _ints(value: Any) -> list[int]:
    """A tag value (int, tuple or BYTE string) as a list of ints."""
    if isinstance(value, bytes | bytearray):
        return list(value)
    return [int(x) for x in np.asarray(value).ravel()]


def _bayer_letters(path: str, dims: tuple[int, ...], values: list[int]) -> str:
    """The 2x2 tile of CFARepeatPatternDim/CFAPattern as letters, or a clear refusal."""
    if dims == (6, 6) and len(values) == 36:
        raise RawnerfError(path, "non-Bayer sensor: Fujifilm X-Trans 6x6 CFA")
    if dims != (2, 2):
        raise RawnerfError(
            path, f"non-Bayer sensor or damaged CFA tags: CFARepeatPatternDim {list(dims)} with {len(values)} CFAPattern values"
        )
    if len(values) != 4 or any(v not in _CFA_LETTERS for v in values):
        raise RawnerfError(path, f"DNG tag CFAPattern {values} is not a 2x2 tile of colours 0 (R), 1 (G), 2 (B)")
    letters = "".join(_CFA_LETTERS[v] for v in values)
    if letters not in ("RGGB", "BGGR", "GRBG", "GBRG"):
        raise RawnerfError(path, f"non-Bayer CFA tile {letters!r} (DNG tag CFAPattern {values})")
    return letters


def _layout(path: str, rt: Any) -> dict[str, Any]:
    """Active area, CFA tile, black and white levels from a CFA raw IFD's tags, checked.

    The ActiveArea is checked against the image size later, with the size itself.
    """
    out: dict[str, Any] = {}
    if (t := rt.get(50829)) is not None:
        v = _ints(t.value)
        if len(v) != 4 or v[0] < 0 or v[1] < 0 or v[2] <= v[0] or v[3] <= v[1]:
            raise RawnerfError(path, f"DNG tag ActiveArea {v} is not (top, left, bottom, right)")
        if v[2] - v[0] < 2 or v[3] - v[1] < 2:
            raise RawnerfError(path, f"DNG tag ActiveArea {v} is smaller than one 2x2 Bayer tile")
        out["active_area"] = tuple(v)
    dim = rt.get(33421)
    pat = rt.get(33422)
    if pat is None:
        raise RawnerfError(path, "DNG has no CFAPattern tag: the Bayer layout of the mosaic is unknown")
    out["cfa_pattern"] = _bayer_letters(path, tuple(_ints(dim.value)) if dim is not None else (2, 2), _ints(pat.value))
    if (t := rt.get(50714)) is not None:
        values = _tag_numbers(t)
        rdim = rt.get(50713)
        rep = tuple(_ints(rdim.value)) if rdim is not None else (1, 1)
        if rep not in ((1, 1), (2, 2)):
            raise RawnerfError(path, f"DNG BlackLevelRepeatDim {list(rep)} is not supported (1x1 or 2x2)")
        if values.size != rep[0] * rep[1]:
            raise RawnerfError(
                path, f"DNG BlackLevel has {values.size} values, but BlackLevelRepeatDim {list(rep)} needs {rep[0] * rep[1]}"
            )
        black = np.full((2, 2), values[0], dtype=np.float32) if rep == (1, 1) else values.reshape(2, 2).astype(np.float32)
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
        if np.any(black < 0):
            raise RawnerfError(path, f"DNG tag BlackLevel {black.ravel().tolist()} is negative")
        out["black_level"] = black
    if (t := rt.get(50717)) is not None:
        white = _tag_numbers(t)
        if white.size < 1 or not np.all(np.isfinite(white)):
            raise RawnerfError(path, f"DNG tag WhiteLevel has {white.size} finite values, expected 1")
        if not 0 < white[0] <= 65535:
            raise RawnerfError(path, f"DNG tag WhiteLevel {float(white[0]):g} is outside 1..65535 (16-bit samples)")
        out["white_level"] = float(white[0])
    return out
