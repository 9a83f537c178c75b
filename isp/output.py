"""Writing a developed image; the output file's extension picks the format.

========  ==========================================  ============================
suffix    what is written                             how
========  ==========================================  ============================
.png      sRGB, 8 or 16 bit, Huffman-coded or stored  :mod:`rawnerf.isp.png`
          (``OutputOptions``)
.jpg      sRGB, 8 bit, quality ``jpeg_quality``       OpenImageIO (libjpeg)
.tif      sRGB, 16 bit, uncompressed                  tifffile
.exr      linear Rec.709, half or float, unclipped,   :func:`rawnerf.rawio.write_exr`
          Rec.709 chromaticities, develop settings
          and capture metadata in the header
========  ==========================================  ============================

Every file is written to a temporary name and renamed (:func:`atomic_output`).
The EXIF orientation of the capture is applied to the pixels (the files are
written upright, orientation 1).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..rawio import Metadata, RawnerfError, atomic_output, write_exr
from .develop import DevelopPlan, develop_display_codes, develop_linear
from .png import PngCompression, encode_png
from .stages import orient

OutputFormat = Literal["png", "jpg", "tif", "exr"]
#: File suffixes (lower case) and the format each one selects.
SUFFIX_FORMATS: dict[str, OutputFormat] = {
    ".png": "png",
    ".jpg": "jpg",
    ".jpeg": "jpg",
    ".tif": "tif",
    ".tiff": "tif",
    ".exr": "exr",
}


@dataclasses.dataclass(frozen=True)
class OutputOptions:
    """How each format is encoded.

    Attributes:
        png_bits: 8 or 16 bits per channel for PNG.
        png_compression: "huffman" (the default) or "none": stored rows, ~15x
            faster to encode and ~1.4x the bytes (see :mod:`rawnerf.isp.png`).
        jpeg_quality: 1..100 for JPEG.
        exr_pixel: "half" (16-bit float) or "float" (32-bit) for EXR; half values
            beyond 65504 are written as float with a warning, never as Inf.
    """

    png_bits: Literal[8, 16] = 8
    png_compression: PngCompression = "huffman"
    jpeg_quality: int = 95
    exr_pixel: Literal["half", "float"] = "half"

    def __post_init__(self) -> None:
        if self.png_bits not in (8, 16):
            raise RawnerfError(None, f"PNG bit depth {self.png_bits} must be 8 or 16")
        if self.png_compression not in ("huffman", "none"):
            raise RawnerfError(None, f"PNG compression {self.png_compression!r} must be 'huffman' or 'none'")
        if not (1 <= int(self.jpeg_quality) <= 100):
            raise RawnerfError(None, f"JPEG quality {self.jpeg_quality} must be within 1..100")
        if self.exr_pixel not in ("half", "float"):
            raise RawnerfError(None, f"EXR pixel type {self.exr_pixel!r} must be 'half' or 'float'")


def output_format(path: str | os.PathLike[str]) -> OutputFormat:
    """The format an output path's suffix selects.

    Raises:
        RawnerfError: an unknown or missing suffix.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIX_FORMATS:
        known = ", ".join(sorted(SUFFIX_FORMATS))
        raise RawnerfError(path, f"unknown output format {suffix or '(no suffix)'!r}; use one of {known}")
    return SUFFIX_FORMATS[suffix]


def display_bits(fmt: OutputFormat, options: OutputOptions) -> int:
    """Bits per channel of a display format (PNG per options, JPEG 8, TIFF 16)."""
    return {"png": options.png_bits, "jpg": 8, "tif": 16}[fmt]


def _oserror(path: str | os.PathLike[str], exc: OSError) -> RawnerfError:
    return RawnerfError(path, f"cannot write the file ({exc.strerror or exc})")


def write_display_image(
    path: str | os.PathLike[str], codes: np.ndarray, *, options: OutputOptions = OutputOptions()
) -> None:
    """Writes (H, W, 3) uint8 / uint16 sRGB code values as PNG, JPEG or TIFF (by suffix), atomically.

    Raises:
        RawnerfError: an unknown suffix, a bit depth the format cannot hold, or an
            unwritable destination.
    """
    fmt = output_format(path)
    if fmt == "exr":
        raise RawnerfError(path, "EXR holds linear values; write it with write_developed or rawio.write_exr")
    if codes.ndim != 3 or codes.shape[2] != 3 or codes.dtype not in (np.uint8, np.uint16):
        raise RawnerfError(path, f"expected (H, W, 3) uint8 or uint16 code values, got {codes.shape} {codes.dtype}")
    if fmt == "jpg" and codes.dtype != np.uint8:
        raise RawnerfError(path, "JPEG holds 8 bits per channel; quantise to 8 bits first")
    try:
        with atomic_output(path) as tmp:
            if fmt == "png":
                tmp.write_bytes(encode_png(codes, compression=options.png_compression))
            elif fmt == "tif":
                import tifffile

                tifffile.imwrite(tmp, codes, photometric="rgb", software="rawnerf", metadata=None)
            else:
                _write_jpeg(tmp, codes, options.jpeg_quality, path)
    except OSError as exc:
        raise _oserror(path, exc) from None


def _write_jpeg(tmp: Path, codes: np.ndarray, quality: int, path: str | os.PathLike[str]) -> None:
    import OpenImageIO as oiio

    h, w, c = codes.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    spec.attribute("Compression", f"jpeg:{int(quality)}")
    spec.attribute("oiio:ColorSpace", "sRGB")
    spec.attribute("Software", "rawnerf")
    out = oiio.ImageOutput.create(str(tmp))
    if out is None or not out.open(str(tmp), spec):
        raise RawnerfError(path, f"cannot open for writing ({oiio.geterror().strip()})")
    try:
        if not out.write_image(np.ascontiguousarray(codes)):
            raise RawnerfError(path, f"JPEG write failed ({out.geterror().strip()})")
    finally:
        out.close()


def exr_attributes(plan: DevelopPlan, metadata: Metadata | None, source: str = "") -> dict[str, Any]:
    """EXR header attributes: capture metadata (standard names where EXR has them) and the develop."""
    attrs: dict[str, Any] = {"rawnerf:develop": json.dumps(plan.describe(), sort_keys=True)}
    if source:
        attrs["rawnerf:source"] = os.fspath(source)
    if metadata is not None:
        if metadata.exposure_time_s is not None:
            attrs["ExposureTime"] = float(metadata.exposure_time_s)
        if metadata.f_number is not None:
            attrs["FNumber"] = float(metadata.f_number)
        if metadata.iso is not None:
            attrs["rawnerf:iso"] = float(metadata.iso)
        camera = " ".join(v for v in (metadata.make, metadata.model) if v)
        if camera:
            attrs["rawnerf:camera"] = camera
    attrs["rawnerf:exposure_gain"] = float(plan.exposure_gain)
    return attrs


def write_developed(
    path: str | os.PathLike[str],
    camera_rgb: np.ndarray,
    plan: DevelopPlan,
    *,
    saturated: np.ndarray | None = None,
    orientation: int = 1,
    options: OutputOptions = OutputOptions(),
    metadata: Metadata | None = None,
    source: str = "",
) -> None:
    """Develops ``camera_rgb`` with ``plan`` and writes it in the format ``path``'s suffix selects.

    Args:
        path: output file, .png / .jpg / .tif / .exr; written atomically.
        camera_rgb: (H, W, 3) float32 linear camera RGB (bin_bayer's output), or
            linear Rec.709 with an identity colour transform.
        plan: from :func:`rawnerf.isp.plan_develop`.
        saturated: (H, W) bool, for the display formats' highlight clip.
        orientation: EXIF orientation applied to the pixels.
        options: per-format encoding options.
        metadata: capture metadata for the EXR header.
        source: the input file, recorded in the EXR header.

    Raises:
        RawnerfError: an unknown suffix or an unwritable destination.
    """
    fmt = output_format(path)
    if fmt == "exr":
        linear = np.asarray(orient(develop_linear(camera_rgb, plan), orientation))
        try:
            write_exr(path, linear, pixel_type=options.exr_pixel, attributes=exr_attributes(plan, metadata, source))
        except OSError as exc:
            raise _oserror(path, exc) from None
        return
    codes = develop_display_codes(camera_rgb, plan, display_bits(fmt, options), saturated)
    write_display_image(path, np.ascontiguousarray(orient(codes, orientation)), options=options)
