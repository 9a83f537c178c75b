"""Opening camera raw files into a typed record.

Conventions for the whole module:

- ``cfa``: (H, W) uint16 Bayer mosaic of the *active area* (sensor margins and
  optical-black columns cropped off), in digital numbers (DN), as stored.
- ``cfa_pattern``: the 2x2 Bayer tile as four letters in row-major order, e.g.
  ``"RGGB"`` means cfa[0, 0] is red, cfa[0, 1] and cfa[1, 0] are green and
  cfa[1, 1] is blue. It is given for the active area's origin, so a crop by an odd
  number of rows or columns never shifts the phase silently.
- ``black_level``: (2, 2) float32 DN, the black of each site of the tile, at the
  same positions as ``cfa_pattern`` (LibRaw reports it per *colour index*; it is
  remapped to positions here).
- ``white_level``: DN at or above which a site is saturated (some cameras store
  values a little above it; they count as saturated too).

Before LibRaw sees a file, it is checked from the outside in, so that damage gives
a clear error instead of garbage pixels, a hang or a huge allocation: a regular,
non-empty file within :class:`~rawnerf.rawio.limits.Limits` (no FIFO, device,
folder or link loop is ever opened); for TIFF-based raws, pixel data that lies
inside the file (LibRaw zero-fills a file cut short) and outside its header and
IFD; for DNGs, the declared size against the limits, a CFA photometric with one
8-16 bit sample, strips holding exactly the uncompressed mosaic (or starting like
the declared JPEG/deflate stream) and the layout tags (:mod:`rawnerf.rawio.dng`).

Pixels, pattern and levels come from LibRaw (rawpy). For DNGs the metadata comes
from the file's own tags (:mod:`rawnerf.rawio.dng`); for other LibRaw formats
(ARW, NEF, CR2, RAF, ...) exposure comes from ``raw.other`` and the colour matrix
from LibRaw's built-in table, and ``Metadata.matrix_source`` says which.
"""

from __future__ import annotations

import dataclasses
import os
import struct
from typing import Any, Literal

import numpy as np

from .cstderr import catch_c_stderr
from .dng import COMPRESSION_JPEG_XL, PHOTOMETRIC_CFA, PHOTOMETRIC_LINEAR_RAW, DngTags, RawData, read_dng_tags
from .errors import RawnerfError
from .limits import Limits, input_file_size

#: File suffixes (lower case) of the camera raw formats LibRaw reads; DNG first.
RAW_SUFFIXES = frozenset(
    ".dng .arw .srf .sr2 .nef .nrw .cr2 .cr3 .crw .raf .orf .rw2 .rwl .pef .ptx .srw .3fr .fff .iiq "
    ".erf .kdc .dcr .mrw .mos .mef .raw .x3f .gpr".split()
)
#: Refuse files that declare more pixels than this before decoding (0.5 Gpix; see :class:`Limits`).
DEFAULT_MAX_PIXELS = Limits().max_pixels
#: DNG CalibrationIlluminant code of D65, which LibRaw's table is measured for.
ILLUMINANT_D65 = 21

MatrixSource = Literal["dng", "libraw-table", "none"]
_BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
_LIBRAW_FLIP_TO_EXIF = {0: 1, 3: 3, 5: 8, 6: 6}


@dataclasses.dataclass(frozen=True, eq=False)
class Metadata:
    """Capture metadata; None where the file does not say.

    Matrices are (3, 3) float32 (rows are output channels): ``color_matrix_*`` map
    XYZ -> camera RGB, ``forward_matrix_*`` map white-balanced camera RGB ->
    XYZ(D50), ``camera_calibration_*`` are per-unit corrections of the camera space.
    Illuminants are EXIF LightSource codes (17 standard A, 21 D65, ...).
    """

    make: str | None = None
    model: str | None = None
    unique_camera_model: str | None = None
    exposure_time_s: float | None = None
    iso: float | None = None
    f_number: float | None = None
    focal_length_mm: float | None = None
    focal_plane_px_per_mm: float | None = None  # sensor pixels per mm along x (EXIF FocalPlaneXResolution / unit)
    focal_length_35mm: float | None = None  # EXIF FocalLengthIn35mmFilm (mm, a whole number)
    orientation: int = 1
    baseline_exposure: float = 0.0
    as_shot_neutral: np.ndarray | None = None  # (3,) camera RGB of the white
    as_shot_white_xy: np.ndarray | None = None  # (2,) CIE xy of the white
    color_matrix_1: np.ndarray | None = None
    color_matrix_2: np.ndarray | None = None
    calibration_illuminant_1: int | None = None
    calibration_illuminant_2: int | None = None
    forward_matrix_1: np.ndarray | None = None
    forward_matrix_2: np.ndarray | None = None
    camera_calibration_1: np.ndarray | None = None
    camera_calibration_2: np.ndarray | None = None
    analog_balance: np.ndarray | None = None  # (3,)
    noise_profile: tuple[tuple[float, float], ...] | None = None
    matrix_source: MatrixSource = "none"
    is_dng: bool = False

    def require_exposure_time(self, path: str) -> float:
        """The shutter time in seconds, or a clear error saying how to supply it."""
        if self.exposure_time_s is None:
            raise RawnerfError(
                path,
                "no exposure time in the file (EXIF ExposureTime is missing); supply it with "
                "--exposure-time SECONDS (or exposure_time_s=...) or fix the file with "
                "`exiftool -ExposureTime=1/100 FILE`",
            )
        return self.exposure_time_s

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (arrays as nested lists)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = [list(p) for p in v]
            out[f.name] = v
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Metadata:
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                continue
            v = d[f.name]
            if f.name == "noise_profile" and v is not None:
                v = tuple((float(s), float(o)) for s, o in v)
            elif isinstance(v, list):
                v = np.asarray(v, dtype=np.float32)
            kwargs[f.name] = v
        return cls(**kwargs)


@dataclasses.dataclass(frozen=True, eq=False)
class RawImage:
    """One raw frame: the active-area mosaic, its layout, levels and metadata."""

    cfa: np.ndarray  # (H, W) uint16 DN
    cfa_pattern: str  # e.g. "RGGB", for cfa[0:2, 0:2]
    black_level: np.ndarray  # (2, 2) float32 DN, per site of the tile
    white_level: float  # DN
    metadata: Metadata
    source: str = ""  # the file it came from, "" when made in memory

    def __post_init__(self) -> None:
        if self.cfa.ndim != 2 or self.cfa.dtype != np.uint16:
            raise ValueError(f"cfa must be (H, W) uint16, got {self.cfa.shape} {self.cfa.dtype}")
        if self.cfa_pattern not in _BAYER_PATTERNS:
            raise ValueError(f"cfa_pattern must be one of {_BAYER_PATTERNS}, got {self.cfa_pattern!r}")
        if self.black_level.shape != (2, 2):
            raise ValueError(f"black_level must be (2, 2), got {self.black_level.shape}")
        if not np.all(self.black_level < self.white_level):
            raise ValueError(f"black levels {self.black_level.ravel().tolist()} must be below white {self.white_level}")

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.cfa.shape[0]), int(self.cfa.shape[1]))

    def summary(self) -> dict[str, Any]:
        """The record without the pixels, JSON-ready."""
        return {
            "source": self.source,
            "shape": list(self.shape),
            "cfa_pattern": self.cfa_pattern,
            "black_level": self.black_level.tolist(),
            "white_level": self.white_level,
            "metadata": self.metadata.to_json(),
        }


def _check_raw_data(path: str, data: RawData | None) -> None:
    """Refuses pixel data that lies beyond the end of the file or inside its header or IFD.

    LibRaw reads what is there and zero-fills the rest, so a file cut short would
    decode into an image with a black (or garbage) bottom instead of an error.
    """
    if data is None:
        return
    if data.end > data.file_size:
        raise RawnerfError(
            path,
            f"truncated: the raw image data ends at byte {data.end}, but the file has only {data.file_size} bytes "
            "(an incomplete copy or download?)",
        )
    ifd_start, ifd_end = data.ifd_span
    if data.start < data.header_end or (data.start < ifd_end and data.end > ifd_start):
        raise RawnerfError(
            path, f"damaged: the raw image data (StripOffsets/TileOffsets at byte {data.start}) overlaps the TIFF header or IFD"
        )


def _check_dng_before_decode(path: str, tags: DngTags, limits: Limits) -> None:
    """Refuses what LibRaw cannot decode, or would decode wrongly, from the tags alone."""
    if tags.raw_compression == COMPRESSION_JPEG_XL:
        raise RawnerfError(
            path,
            "JPEG XL compressed DNG (Compression 52546) is not supported by the bundled LibRaw; "
            "re-save it without JPEG XL (e.g. Adobe DNG Converter, compatibility 'DNG 1.6' or older)",
        )
    if tags.raw_photometric == PHOTOMETRIC_LINEAR_RAW:
        raise RawnerfError(
            path,
            "non-Bayer sensor data: LinearRaw DNG (already demosaiced RGB), rawnerf needs the Bayer mosaic",
        )
    if tags.raw_photometric != PHOTOMETRIC_CFA:
        got = "no PhotometricInterpretation tag" if tags.raw_photometric is None else f"PhotometricInterpretation {tags.raw_photometric}"
        raise RawnerfError(path, f"DNG raw image has {got}, not CFA (32803): rawnerf needs the Bayer mosaic")
    if tags.raw_width is None or tags.raw_height is None:
        raise RawnerfError(path, "DNG raw image has no ImageWidth or ImageLength tag; the file is damaged")
    limits.check_dimensions(path, tags.raw_width, tags.raw_height, "raw image")
    spp = 1 if tags.raw_samples_per_pixel is None else tags.raw_samples_per_pixel
    if spp != 1:
        raise RawnerfError(path, f"DNG CFA image with SamplesPerPixel {spp}; a Bayer mosaic has 1")
    bits = tags.raw_bits_per_sample or (1,)  # TIFF's default is 1 bit
    if len(bits) != spp or not 8 <= bits[0] <= 16:
        raise RawnerfError(path, f"DNG BitsPerSample {list(bits)} is not supported (one value, 8 to 16 bits)")
    if tags.raw_data is None:
        raise RawnerfError(path, "DNG raw image has no StripOffsets/TileOffsets or byte counts: no pixel data")
    _check_raw_data(path, tags.raw_data)
    if tags.raw_compression in (None, 1):
        _check_uncompressed_size(path, tags, bits[0])
    else:
        _check_compressed_start(path, tags.raw_compression, tags.raw_data)
    if tags.active_area is not None:
        top, left, bottom, right = tags.active_area
        if bottom > tags.raw_height or right > tags.raw_width:
            raise RawnerfError(
                path, f"DNG tag ActiveArea {list(tags.active_area)} reaches beyond the {tags.raw_width}x{tags.raw_height} image"
            )


def _check_uncompressed_size(path: str, tags: DngTags, bits: int) -> None:
    """An uncompressed mosaic's strips or tiles must hold exactly its bytes (a pad byte each allowed)."""
    data = tags.raw_data
    assert data is not None and tags.raw_width is not None and tags.raw_height is not None
    if data.tile_shape is not None:
        rows, cols = data.tile_shape
        needed = data.chunks * rows * ((cols * bits + 7) // 8)
        what = "TileByteCounts"
    else:
        needed = tags.raw_height * ((tags.raw_width * bits + 7) // 8)
        what = "StripByteCounts"
    if not needed <= data.nbytes <= needed + data.chunks:
        raise RawnerfError(
            path,
            f"damaged: {what} total {data.nbytes} bytes, but the declared {tags.raw_width}x{tags.raw_height} "
            f"{bits}-bit mosaic needs {needed} bytes",
        )


_JPEG_COMPRESSIONS = {6: "JPEG", 7: "lossless JPEG", 34892: "lossy JPEG"}
_DEFLATE_COMPRESSIONS = (8, 32946)


def _check_compressed_start(path: str, compression: int, data: RawData) -> None:
    """A JPEG strip must start with SOI (FF D8), a deflate one with a zlib header: else it is not what the tag says."""
    head = data.head
    if compression in _JPEG_COMPRESSIONS:
        ok, name = head[:2] == b"\xff\xd8", _JPEG_COMPRESSIONS[compression]
    elif compression in _DEFLATE_COMPRESSIONS:
        ok, name = len(head) >= 2 and head[0] & 0x0F == 8 and (head[0] << 8 | head[1]) % 31 == 0, "deflate"
    else:
        return  # LibRaw judges the others
    if not ok:
        raise RawnerfError(
            path, f"damaged: Compression {compression} ({name}), but the raw data does not start like a {name} stream"
        )


def _pattern_of(raw: Any, path: str) -> tuple[str, np.ndarray]:
    """The 2x2 pattern as letters and as LibRaw colour indices (2, 2)."""
    import rawpy

    if raw.raw_type != rawpy.RawType.Flat:
        raise RawnerfError(path, "non-Bayer sensor data: LinearRaw/stacked image (already demosaiced)")
    pattern = raw.raw_pattern
    desc = raw.color_desc.decode("ascii", "replace")
    if pattern is None:
        raise RawnerfError(path, "non-Bayer sensor (no CFA pattern: Foveon or monochrome sensor)")
    pattern = np.asarray(pattern)
    if pattern.shape == (6, 6):
        raise RawnerfError(path, "non-Bayer sensor: Fujifilm X-Trans 6x6 CFA")
    if pattern.shape != (2, 2) or desc[:3] != "RGB" or raw.num_colors != 3:
        raise RawnerfError(
            path, f"non-Bayer sensor: {pattern.shape[0]}x{pattern.shape[1]} CFA with colours {desc!r}"
        )
    letters = "".join(desc[int(c)] for c in pattern.ravel())
    if letters not in _BAYER_PATTERNS:
        raise RawnerfError(path, f"non-Bayer sensor: CFA tile {letters!r}")
    return letters, pattern


#: LibRaw fills with 0 whatever pixel data a file declares but does not hold (a header-only
#: 12 KB RW2 decoded to 99.8 % zeros at a black level of 15), whatever the container. A sensor's
#: dark sites scatter around black, so with a black level above 0 a mosaic whose sites are
#: mostly exactly 0, or which has whole rows of exact zeros, lost its data.
MISSING_DATA_SITE_SHARE = 0.5
MISSING_DATA_ROW_SHARE = 0.01


def check_pixel_data(path: str, cfa: np.ndarray, black: np.ndarray) -> None:
    """Refuses an (H, W) uint16 mosaic whose pixel data is missing or cut short (see above).

    ``black``: the per-site black levels; with a black level of 0 an exact 0 is an
    ordinary dark site and nothing is refused. Samples screen the mosaic first (every
    16th row; three columns), so a normal 24 Mpix one costs about half a millisecond.
    """
    if float(np.min(black)) <= 0:
        return
    sample = cfa[::16]  # whole rows: contiguous, so cheap to read
    if np.count_nonzero(sample == 0) > MISSING_DATA_SITE_SHARE * sample.size:
        share = np.count_nonzero(cfa == 0) / cfa.size
        if share > MISSING_DATA_SITE_SHARE:
            raise RawnerfError(path, f"pixel data missing or cut short: {100 * share:.3g} % of the sensor sites are exactly 0 "
                               f"while the black level is {float(np.min(black)):g}")  # fmt: skip
    # A row of exact zeros is 0 at its first, middle and last site: only such rows are read whole.
    candidates = np.flatnonzero((cfa[:, 0] == 0) & (cfa[:, cfa.shape[1] // 2] == 0) & (cfa[:, -1] == 0))
    if candidates.size > MISSING_DATA_ROW_SHARE * cfa.shape[0]:
        rows = int(np.count_nonzero(~np.any(cfa[candidates], axis=1)))
        if rows > max(1, MISSING_DATA_ROW_SHARE * cfa.shape[0]):
            raise RawnerfError(path, f"pixel data missing or cut short: {rows} of {cfa.shape[0]} sensor rows are exactly 0 "
                               f"while the black level is {float(np.min(black)):g}")  # fmt: skip


def _neutral_from_libraw(raw: Any) -> np.ndarray | None:
    # camera_whitebalance is not normalised for non-DNG files (ARW: [2528, 1024, ...]).
    wb = np.asarray(raw.camera_whitebalance, dtype=np.float64)
    if wb.size < 3 or not np.all(np.isfinite(wb[:3])) or np.any(wb[:3] <= 0):
        return None
    gains = wb[:3] / wb[1]
    return (1.0 / gains).astype(np.float32)


def _metadata_from_libraw(raw: Any) -> Metadata:
    other = raw.other
    xyz_to_cam = np.asarray(raw.rgb_xyz_matrix, dtype=np.float32)[:3, :3]
    has_matrix = bool(np.any(xyz_to_cam != 0)) and bool(np.all(np.isfinite(xyz_to_cam)))

    def positive(v: float) -> float | None:
        return float(v) if v is not None and np.isfinite(v) and v > 0 else None

    return Metadata(
        exposure_time_s=positive(other.shutter_speed),
        iso=positive(other.iso_speed),
        f_number=positive(other.aperture),
        focal_length_mm=positive(other.focal_length),
        orientation=_LIBRAW_FLIP_TO_EXIF.get(int(raw.sizes.flip), 1),
        as_shot_neutral=_neutral_from_libraw(raw),
        # LibRaw's table holds Adobe's D65 ColorMatrix for the model.
        color_matrix_1=xyz_to_cam if has_matrix else None,
        calibration_illuminant_1=ILLUMINANT_D65 if has_matrix else None,
        matrix_source="libraw-table" if has_matrix else "none",
    )


def _with_tiff_exif(tags: DngTags, meta: Metadata) -> Metadata:
    """LibRaw's metadata, with the exact EXIF rationals of a TIFF-based raw where present."""
    return dataclasses.replace(
        meta,
        make=tags.make or meta.make,
        model=tags.model or meta.model,
        unique_camera_model=tags.unique_camera_model or meta.unique_camera_model,
        exposure_time_s=tags.exposure_time_s or meta.exposure_time_s,
        iso=tags.iso or meta.iso,
        f_number=tags.f_number or meta.f_number,
        focal_length_mm=tags.focal_length_mm or meta.focal_length_mm,
        focal_plane_px_per_mm=tags.focal_plane_px_per_mm,
        focal_length_35mm=tags.focal_length_35mm,
    )


def _metadata_from_dng(tags: DngTags, fallback: Metadata) -> Metadata:
    has_matrix = tags.color_matrix_1 is not None or tags.color_matrix_2 is not None
    return Metadata(
        make=tags.make,
        model=tags.model,
        unique_camera_model=tags.unique_camera_model,
        exposure_time_s=tags.exposure_time_s or fallback.exposure_time_s,
        iso=tags.iso or fallback.iso,
        f_number=tags.f_number or fallback.f_number,
        focal_length_mm=tags.focal_length_mm or fallback.focal_length_mm,
        focal_plane_px_per_mm=tags.focal_plane_px_per_mm,
        focal_length_35mm=tags.focal_length_35mm,
        orientation=tags.orientation or fallback.orientation,
        baseline_exposure=tags.baseline_exposure or 0.0,
        as_shot_neutral=tags.as_shot_neutral,
        as_shot_white_xy=tags.as_shot_white_xy,
        color_matrix_1=tags.color_matrix_1,
        color_matrix_2=tags.color_matrix_2,
        calibration_illuminant_1=tags.calibration_illuminant_1,
        calibration_illuminant_2=tags.calibration_illuminant_2,
        forward_matrix_1=tags.forward_matrix_1,
        forward_matrix_2=tags.forward_matrix_2,
        camera_calibration_1=tags.camera_calibration_1,
        camera_calibration_2=tags.camera_calibration_2,
        analog_balance=tags.analog_balance,
        noise_profile=tags.noise_profile,
        matrix_source="dng" if has_matrix else "none",
        is_dng=True,
    )


def _libraw_said(said: list[str]) -> str:
    """LibRaw's own printed reports, for the end of an error message ("" when it printed none)."""
    return f"; LibRaw: {'; '.join(said)}" if said else ""


def _libraw_message(exc: Exception) -> str:
    """rawpy's messages come as bytes reprs (b'Input/output error'): the text alone."""
    text = str(exc)
    if len(text) >= 3 and text[:2] in ("b'", 'b"') and text[-1] == text[1]:
        text = text[2:-1]
    return text


#: TIFF-like headers whose IFD0 holds Make and Model but which tifffile does not open:
#: Panasonic RW2 / RAW ("IIU\0") and Olympus ORF ("IIRO", "IIRS", "MMOR").
_TIFF_LIKE = (b"IIU\x00", b"IIRO", b"IIRS", b"MMOR")


def container_make_model(path: str) -> tuple[str | None, str | None]:
    """(Make, Model) from IFD0 of a TIFF-like raw that tifffile does not read (see ``_TIFF_LIKE``).

    LibRaw knows the camera of such a file but rawpy does not expose it; the tags are
    read directly: a byte order, a 4-byte IFD0 offset, 12-byte entries (tag 271 Make,
    272 Model, type 2 ASCII). Anything that does not parse gives (None, None).
    """
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if head[:4] not in _TIFF_LIKE:
                return None, None
            order = "<" if head[:2] == b"II" else ">"
            f.seek(struct.unpack(order + "I", head[4:8])[0])
            (count,) = struct.unpack(order + "H", f.read(2))
            entries = [struct.unpack(order + "HHII", f.read(12)) for _ in range(min(count, 512))]
            found: dict[int, str] = {}
            for tag, typ, n, value in entries:
                if tag in (271, 272) and typ == 2 and 0 < n <= 256:
                    if n <= 4:
                        raw = struct.pack(order + "I", value)[:n]
                    else:
                        f.seek(value)
                        raw = f.read(n)
                    text = raw.split(b"\x00", 1)[0].decode("ascii", "replace").strip()
                    found[tag] = text or None  # type: ignore[assignment]
    except (OSError, struct.error):
        return None, None
    return found.get(271), found.get(272)


def _is_tiff(path: str) -> bool:
    """True for files with a TIFF or BigTIFF header (DNG, ARW, NEF, ... are TIFFs)."""
    with open(path, "rb") as f:
        head = f.read(4)
    return head in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")


def read_raw(
    path: str | os.PathLike[str],
    *,
    exposure_time_s: float | None = None,
    limits: Limits = Limits(),
) -> RawImage:
    """Opens a camera raw file (DNG, ARW, NEF, CR2, RAF, ...) into a :class:`RawImage`.

    Args:
        path: the raw file; it is only read.
        exposure_time_s: overrides (or supplies a missing) shutter time, seconds.
        limits: file size and declared dimensions refused before decoding.

    Raises:
        RawnerfError: missing, unreadable, non-raw, damaged, truncated, too large or
            unsupported file, or a non-Bayer sensor; the message names the file and
            the reason.
    """
    path = os.fspath(path)
    input_file_size(path, limits, "a raw file")
    try:
        dng_tags = read_dng_tags(path) if _is_tiff(path) else None
        if dng_tags is not None and dng_tags.is_dng:
            _check_dng_before_decode(path, dng_tags, limits)
        elif dng_tags is not None:
            _check_raw_data(path, dng_tags.raw_data)
        return _read_with_libraw(path, dng_tags, exposure_time_s, limits)
    except PermissionError:
        raise RawnerfError(path, "permission denied (cannot read the file)") from None
    except MemoryError:
        raise RawnerfError(path, "out of memory while decoding (the file may declare a huge image)") from None
    except OSError as exc:
        raise RawnerfError(path, f"cannot read the file ({exc.strerror or exc})") from None


def _read_with_libraw(path: str, dng_tags: DngTags | None, exposure_time_s: float | None, limits: Limits) -> RawImage:
    import rawpy

    raw = rawpy.RawPy()
    try:
        try:
            # What LibRaw prints about the file (its damage reports: see .cstderr) is kept for the error.
            with catch_c_stderr(f"{path}: ") as opening:
                raw.open_file(path)
        except rawpy.LibRawFileUnsupportedError:
            raise RawnerfError(path, "not a raw file LibRaw can read (unknown or unsupported format)") from None
        except rawpy.LibRawError as exc:
            raise RawnerfError(path, f"damaged raw file ({type(exc).__name__}: {_libraw_message(exc)}{_libraw_said(opening)})") from None
        s = raw.sizes
        limits.check_dimensions(path, int(s.raw_width), int(s.raw_height), "raw image")
        dng = dng_tags is not None and dng_tags.is_dng
        if dng and (int(s.raw_width), int(s.raw_height)) != (dng_tags.raw_width, dng_tags.raw_height):
            raise RawnerfError(
                path,
                f"damaged: LibRaw decodes a {s.raw_width}x{s.raw_height} image, the DNG tags declare "
                f"{dng_tags.raw_width}x{dng_tags.raw_height}",
            )
        try:
            with catch_c_stderr(f"{path}: ") as decoding:
                letters, pattern = _pattern_of(raw, path)
                # Accessing the mosaic unpacks (decodes) it; copy before LibRaw frees it.
                if dng and dng_tags.active_area is not None:
                    top, left, bottom, right = dng_tags.active_area
                    cfa = np.array(raw.raw_image[top:bottom, left:right], dtype=np.uint16, copy=True)
                else:
                    cfa = np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)
        except rawpy.LibRawError as exc:
            raise RawnerfError(path, f"damaged or truncated raw data ({type(exc).__name__}: {_libraw_message(exc)}"
                                     f"{_libraw_said(opening + decoding)})") from None
        if opening or decoding:
            # LibRaw reports a read past the end or a corrupt block and decodes on, zero-filling: the pixels are not the file's.
            raise RawnerfError(path, f"pixel data damaged or cut short (LibRaw: {'; '.join(opening + decoding)})")
        if cfa.ndim != 2 or cfa.shape[0] < 2 or cfa.shape[1] < 2:
            raise RawnerfError(path, f"raw image has unusable shape {cfa.shape}")
        per_colour = np.asarray(raw.black_level_per_channel, dtype=np.float32)
        black = per_colour[pattern].astype(np.float32)
        white = float(raw.white_level)
        if dng_tags is not None and dng_tags.is_dng:
            # LibRaw mis-anchors patterns at an odd ActiveArea origin: the tags are exact.
            letters = dng_tags.cfa_pattern or letters
            black = dng_tags.black_level if dng_tags.black_level is not None else black
            white = dng_tags.white_level or white
        if not np.all(black < white):
            raise RawnerfError(path, f"black levels {black.ravel().tolist()} are not below the white level {white}")
        check_pixel_data(path, cfa, black)
        meta = _metadata_from_libraw(raw)
    finally:
        raw.close()
    if dng_tags is not None:
        meta = _metadata_from_dng(dng_tags, meta) if dng_tags.is_dng else _with_tiff_exif(dng_tags, meta)
    elif meta.make is None and meta.model is None:
        make, model = container_make_model(path)
        meta = dataclasses.replace(meta, make=make, model=model)
    if exposure_time_s is not None:
        if not (np.isfinite(exposure_time_s) and exposure_time_s > 0):
            raise RawnerfError(path, f"exposure time override {exposure_time_s} s must be positive")
        meta = dataclasses.replace(meta, exposure_time_s=float(exposure_time_s))
    return RawImage(cfa=cfa, cfa_pattern=letters, black_level=black, white_level=white, metadata=meta, source=path)
