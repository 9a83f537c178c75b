"""Writing a Bayer mosaic and its metadata as a DNG (tifffile), for tests and synthetic captures.

The file is a single-IFD DNG: IFD0 holds the uncompressed (H, W) uint16 mosaic of
the whole sensor (``NewSubfileType`` 0, ``PhotometricInterpretation`` CFA) and
every tag of :mod:`rawnerf.rawio.dng`, plus the layout tags LibRaw needs:

- ``CFARepeatPatternDim`` (33421) = (2, 2) and ``CFAPattern`` (33422): the tile as
  colour indices 0 R, 1 G, 2 B (without it LibRaw reads garbage), with
  ``CFAPlaneColor`` (50710) = (0, 1, 2) and ``CFALayout`` (50711) = 1 (square).
- ``BlackLevelRepeatDim`` (50713) = (2, 2) and four ``BlackLevel`` (50714) values
  (without the repeat dim LibRaw silently reads a black of 0), ``WhiteLevel`` (50717).
- ``ActiveArea`` (50829) = (top, left, bottom, right) when the sensor has margins.
  The CFA and black-level patterns are given for the active area's origin, as the
  DNG spec says.

The EXIF tags (ExposureTime, FNumber, ISOSpeedRatings, FocalLength) must sit in an
EXIF sub-IFD, where LibRaw looks for ISO. tifffile refuses to write the ExifIFD
pointer (34665), so a placeholder tag (34664) is written with IFD0, the EXIF IFD is
appended to the file, and the placeholder's code and value are patched to point
at it.
"""

from __future__ import annotations

import os
import struct
from fractions import Fraction
from typing import Any

import numpy as np

from .atomic import atomic_output
from .raw import RawImage

_PLACEHOLDER_TAG = 34664
_EXIF_IFD_TAG = 34665
_COLOUR_INDEX = {"R": 0, "G": 1, "B": 2}
_RATIONAL, _SRATIONAL = 5, 10


def _fraction(value: float, signed: bool) -> tuple[int, int]:
    limit = 2**31 - 1 if signed else 2**32 - 1
    max_den = 1_000_000
    while max_den > 1 and abs(value) * max_den >= limit:
        max_den //= 10
    f = Fraction(float(value)).limit_denominator(max_den)
    if abs(f.numerator) > limit:
        raise ValueError(f"{value} does not fit a TIFF rational")
    return f.numerator, f.denominator


def _rationals(values: Any, signed: bool) -> tuple[int, ...]:
    flat: list[int] = []
    for v in np.asarray(values, dtype=np.float64).ravel():
        flat.extend(_fraction(float(v), signed))
    return tuple(flat)


def _mosaic_with_margins(raw: RawImage, margins: tuple[int, int, int, int]) -> np.ndarray:
    """The whole sensor: the active mosaic surrounded by optical-black margins."""
    top, left, bottom, right = margins
    h, w = raw.shape
    full_h, full_w = h + top + bottom, w + left + right
    if (top, left, bottom, right) == (0, 0, 0, 0):
        return raw.cfa
    # Margins read the black level of their site, with the tile anchored at the active origin.
    yy = (np.arange(full_h) - top) % 2
    xx = (np.arange(full_w) - left) % 2
    full = np.round(raw.black_level[yy[:, None], xx[None, :]]).astype(np.uint16)
    full[top : top + h, left : left + w] = raw.cfa
    return full


def _ifd0_tags(raw: RawImage, margins: tuple[int, int, int, int], full_shape: tuple[int, int]) -> list[tuple]:
    m = raw.metadata
    top, left, bottom, right = margins
    tags: list[tuple] = [
        (271, "s", 0, m.make or "rawnerf", True),
        (272, "s", 0, m.model or "synthetic", True),
        (274, "H", 1, int(m.orientation), True),
        (33421, "H", 2, (2, 2), True),
        (33422, "B", 4, tuple(_COLOUR_INDEX[c] for c in raw.cfa_pattern), True),
        (50706, "B", 4, (1, 4, 0, 0), True),
        (50707, "B", 4, (1, 3, 0, 0), True),
        (50708, "s", 0, m.unique_camera_model or f"{m.make or 'rawnerf'} {m.model or 'synthetic'}", True),
        (50710, "B", 3, (0, 1, 2), True),
        (50711, "H", 1, 1, True),
        (50713, "H", 2, (2, 2), True),
        (50714, _RATIONAL, 4, _rationals(raw.black_level, signed=False), True),
        (50717, "I", 1, int(round(raw.white_level)), True),
        (50730, _SRATIONAL, 1, _rationals([m.baseline_exposure], signed=True), True),
    ]
    if margins != (0, 0, 0, 0):
        tags.append((50829, "I", 4, (top, left, full_shape[0] - bottom, full_shape[1] - right), True))
    for code, matrix in (
        (50721, m.color_matrix_1),
        (50722, m.color_matrix_2),
        (50723, m.camera_calibration_1),
        (50724, m.camera_calibration_2),
        (50964, m.forward_matrix_1),
        (50965, m.forward_matrix_2),
    ):
        if matrix is not None:
            tags.append((code, _SRATIONAL, 9, _rationals(matrix, signed=True), True))
    for code, illuminant in ((50778, m.calibration_illuminant_1), (50779, m.calibration_illuminant_2)):
        if illuminant is not None:
            tags.append((code, "H", 1, int(illuminant), True))
    if m.analog_balance is not None:
        tags.append((50727, _RATIONAL, 3, _rationals(m.analog_balance, signed=False), True))
    if m.as_shot_neutral is not None:
        tags.append((50728, _RATIONAL, 3, _rationals(m.as_shot_neutral, signed=False), True))
    elif m.as_shot_white_xy is not None:
        tags.append((50729, _RATIONAL, 2, _rationals(m.as_shot_white_xy, signed=False), True))
    if m.noise_profile is not None:
        flat = tuple(float(v) for pair in m.noise_profile for v in pair)
        tags.append((51041, "d", len(flat), flat, True))
    tags.append((_PLACEHOLDER_TAG, "I", 1, 0, True))
    return sorted(tags, key=lambda t: t[0])


def _exif_entries(raw: RawImage) -> list[tuple[int, int, int, bytes]]:
    """(code, TIFF type, count, little-endian value bytes) of the EXIF IFD, sorted."""
    m = raw.metadata
    entries: list[tuple[int, int, int, bytes]] = []

    def rational(code: int, value: float) -> None:
        num, den = _fraction(value, signed=False)
        entries.append((code, _RATIONAL, 1, struct.pack("<II", num, den)))

    if m.exposure_time_s is not None:
        rational(33434, m.exposure_time_s)
    if m.f_number is not None:
        rational(33437, m.f_number)
    if m.iso is not None:
        iso = int(round(m.iso))
        entries.append((34855, 3, 1, struct.pack("<H", min(iso, 65535))))
        if iso > 65535:
            # ISOSpeedRatings is a SHORT: larger ISOs go to ISOSpeed with SensitivityType 3.
            entries.append((34864, 3, 1, struct.pack("<H", 3)))
            entries.append((34867, 4, 1, struct.pack("<I", iso)))
    entries.append((36864, 7, 4, b"0230"))
    if m.focal_length_mm is not None:
        rational(37386, m.focal_length_mm)
    if m.focal_plane_px_per_mm is not None:
        rational(41486, m.focal_plane_px_per_mm)
        entries.append((41488, 3, 1, struct.pack("<H", 4)))  # per mm
    if m.focal_length_35mm is not None:
        entries.append((41989, 3, 1, struct.pack("<H", int(round(m.focal_length_35mm)))))
    return sorted(entries)


def _append_exif_ifd(f: Any, entries: list[tuple[int, int, int, bytes]]) -> int:
    """Appends a classic little-endian TIFF IFD at the end of ``f``; returns its offset."""
    f.seek(0, os.SEEK_END)
    if f.tell() % 2:
        f.write(b"\x00")
    ifd_offset = f.tell()
    data_offset = ifd_offset + 2 + 12 * len(entries) + 4
    table, data = bytearray(), bytearray()
    table += struct.pack("<H", len(entries))
    for code, typ, count, value in entries:
        if len(value) <= 4:
            table += struct.pack("<HHI", code, typ, count) + value.ljust(4, b"\x00")
        else:
            table += struct.pack("<HHII", code, typ, count, data_offset + len(data))
            data += value
            if len(data) % 2:
                data += b"\x00"
    table += struct.pack("<I", 0)
    f.write(bytes(table) + bytes(data))
    return ifd_offset


def write_dng(path: str | os.PathLike[str], raw: RawImage, *, margins: tuple[int, int, int, int] = (0, 0, 0, 0)) -> None:
    """Writes ``raw`` as a DNG that rawpy and :func:`rawnerf.rawio.read_raw` read back identically.

    Args:
        path: the output file; written to a temporary name and renamed at the end.
        raw: the active-area mosaic, its pattern, levels and metadata.
        margins: (top, left, bottom, right) sensor margins in pixels around the
            active area, filled with the black level and cropped by readers
            through the ActiveArea tag.
    """
    import tifffile

    if any(v < 0 for v in margins):
        raise ValueError(f"margins must be >= 0, got {margins}")
    full = _mosaic_with_margins(raw, margins)
    with atomic_output(path) as tmp:
        tifffile.imwrite(
            tmp,
            full,
            photometric="cfa",
            subfiletype=0,
            compression=None,
            byteorder="<",
            metadata=None,
            software="rawnerf",
            extratags=_ifd0_tags(raw, margins, full.shape),
        )
        with tifffile.TiffFile(tmp) as tif:
            placeholder = tif.pages[0].tags[_PLACEHOLDER_TAG]
            entry_offset = placeholder.offset
        with open(tmp, "r+b") as f:
            exif_offset = _append_exif_ifd(f, _exif_entries(raw))
            f.seek(entry_offset)
            # Turn the placeholder entry into the ExifIFD pointer (type LONG, count 1).
            f.write(struct.pack("<HHII", _EXIF_IFD_TAG, 4, 1, exif_offset))
