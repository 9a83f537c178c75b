"""Raw and EXR input/output: open any Bayer raw, bin it to linear camera RGB, read and write EXR.

- :func:`read_raw`: DNG, ARW, NEF, CR2, RAF, ... -> :class:`RawImage` (active-area
  (H, W) uint16 mosaic, CFA phase, per-site black, white, metadata).
- :func:`bin_bayer`: :class:`RawImage` -> (H/2, W/2, 3) float32 linear camera RGB
  and a saturation mask.
- :func:`write_dng`: :class:`RawImage` -> DNG with the full metadata.
- :func:`read_exr`, :func:`write_exr`: linear float RGB with header attributes.
- :class:`Limits`: the file size and declared dimensions refused before decoding.

Every failure on bad input is a :class:`RawnerfError` naming the file.
"""

from .atomic import atomic_directory, atomic_output, sha256_of, write_json
from .bayer import bin_bayer, cfa_to_binned_rgb
from .dng import DngTags, read_dng_tags
from .dng_write import write_dng
from .errors import RawnerfError
from .exr import REC709_CHROMATICITIES, read_exr, write_exr
from .limits import Limits, input_file_size
from .raw import DEFAULT_MAX_PIXELS, RAW_SUFFIXES, Metadata, RawImage, read_raw

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "RAW_SUFFIXES",
    "REC709_CHROMATICITIES",
    "DngTags",
    "Limits",
    "Metadata",
    "RawImage",
    "RawnerfError",
    "atomic_directory",
    "atomic_output",
    "write_json",
    "bin_bayer",
    "cfa_to_binned_rgb",
    "input_file_size",
    "read_dng_tags",
    "read_exr",
    "read_raw",
    "sha256_of",
    "write_dng",
    "write_exr",
]
