"""Linear HDR images in OpenEXR, through OpenImageIO.

Images are (H, W, 3) float32 *linear* RGB (scene-referred; 1.0 is not a limit).
Written files carry the ``chromaticities`` attribute (Rec.709/sRGB primaries, D65
white unless told otherwise), since a reader without it must guess, and the
capture metadata as header attributes:

- standard EXR attributes through OpenImageIO's names: ``ExposureTime`` (s, EXR
  ``expTime``), ``FNumber`` (EXR ``aperture``);
- rawnerf's own as ``rawnerf:<name>`` (ISO, camera model, develop settings, ...).

Pitfalls handled here (measured with the OpenImageIO 3.2 wheel): a 1-channel image
must be passed as (H, W, 1), never (H, W), or the pixels are scrambled; half floats
overflow to inf above 65504, so a half write of larger values is written as float32
instead, with a warning; NaN/Inf in a file read is refused.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from .atomic import atomic_output
from .errors import RawnerfError
from .limits import Limits, input_file_size

#: Rec.709 / sRGB primaries and D65 white: (xR, yR, xG, yG, xB, yB, xW, yW).
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
HALF_MAX = 65504.0
#: The first four bytes of every OpenEXR file.
EXR_MAGIC = b"\x76\x2f\x31\x01"

PixelType = Literal["half", "float"]


def oiio_message(text: str, path: str) -> str:
    """OpenImageIO's message on one line, without the path it often repeats (the error names it already)."""
    return " ".join(text.replace(f" ({path})", "").replace(path, "the file").split())


def read_exr(path: str | os.PathLike[str], *, limits: Limits = Limits()) -> tuple[np.ndarray, dict[str, Any]]:
    """Reads an EXR as (H, W, 3) float32 linear RGB plus its header attributes.

    A 1-channel (luminance) file is repeated to 3 channels; alpha and extra channels
    beyond RGB are dropped. The file must really be an OpenEXR (OpenImageIO would
    otherwise open a TIFF or JPEG misnamed .exr by its content), and its declared
    data window must be within ``limits`` before any pixel is read.

    Raises:
        RawnerfError: missing, unreadable, damaged, truncated or too large file,
            not an OpenEXR, a deep image, or NaN/Inf pixels.
    """
    import OpenImageIO as oiio

    path = os.fspath(path)
    input_file_size(path, limits, "an EXR file")
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except PermissionError:
        raise RawnerfError(path, "permission denied (cannot read the file)") from None
    except OSError as exc:
        raise RawnerfError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if magic != EXR_MAGIC:
        raise RawnerfError(path, "not an OpenEXR file (its first bytes are not the EXR signature); is it misnamed?")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise RawnerfError(path, f"not a readable EXR ({oiio_message(oiio.geterror(), path) or 'unknown format'})")
    try:
        if inp.format_name() != "openexr":
            raise RawnerfError(path, f"not an OpenEXR file (it reads as {inp.format_name()})")
        spec = inp.spec()
        limits.check_dimensions(path, spec.width, spec.height, "EXR")
        if spec.deep:
            raise RawnerfError(path, "deep EXR (several samples per pixel) is not supported")
        if not 1 <= spec.nchannels <= 64:
            raise RawnerfError(path, f"EXR declares {spec.nchannels} channels; the file is damaged")
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            raise RawnerfError(path, f"damaged or truncated EXR pixels ({oiio_message(inp.geterror(), path) or 'read failed'})")
        attributes = {a.name: a.value for a in spec.extra_attribs}
    finally:
        inp.close()
        oiio.geterror()  # clear anything pending, or OpenImageIO prints it at exit
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if spec.nchannels == 1:
        rgb = np.repeat(pixels, 3, axis=2)
    elif spec.nchannels >= 3:
        rgb = np.ascontiguousarray(pixels[..., :3])
    else:
        raise RawnerfError(path, f"EXR has {spec.nchannels} channels, expected 1 or at least 3")
    if not np.all(np.isfinite(rgb)):
        bad = int(np.count_nonzero(~np.isfinite(rgb)))
        raise RawnerfError(path, f"EXR holds {bad} NaN or Inf values")
    return rgb, attributes


def write_exr(
    path: str | os.PathLike[str],
    image: np.ndarray,
    *,
    pixel_type: PixelType = "half",
    attributes: Mapping[str, Any] | None = None,
    chromaticities: tuple[float, ...] = REC709_CHROMATICITIES,
) -> None:
    """Writes (H, W, C) float linear pixels (C = 1, 3 or 4) to an EXR atomically.

    Args:
        path: output file (``.exr``); written to a temporary name, then renamed.
        image: (H, W, C) or (H, W) float pixels; must be finite.
        pixel_type: "half" (16-bit float, relative error ~5e-4) or "float" (32-bit).
            Values beyond the half range are written as float32 with a warning.
        attributes: header attributes: str, int, float or sequences of floats.
        chromaticities: primaries and white of the pixels' RGB space.
    """
    import OpenImageIO as oiio

    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 2:
        image = image[..., None]  # (H, W) would be scrambled by the writer
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
        raise ValueError(f"image must be (H, W, C) with C in 1, 3, 4; got {image.shape}")
    if not np.all(np.isfinite(image)):
        raise ValueError(f"{os.fspath(path)}: refusing to write NaN or Inf pixels")
    if pixel_type == "half" and float(np.max(np.abs(image), initial=0.0)) > HALF_MAX:
        warnings.warn(
            f"{os.fspath(path)}: values up to {float(np.max(np.abs(image))):.4g} exceed the half-float "
            f"range ({HALF_MAX}); writing float32 instead",
            stacklevel=2,
        )
        pixel_type = "float"
    h, w, c = image.shape
    spec = oiio.ImageSpec(w, h, c, pixel_type)
    spec.channelnames = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[c]
    spec.attribute("chromaticities", oiio.TypeDesc("float[8]"), tuple(float(v) for v in chromaticities))
    spec.attribute("compression", "zip")
    for name, value in (attributes or {}).items():
        _set_attribute(oiio, spec, name, value)
    with atomic_output(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise RawnerfError(os.fspath(path), f"cannot open for writing ({oiio.geterror().strip()})")
        try:
            if not out.write_image(np.ascontiguousarray(image)):
                raise RawnerfError(os.fspath(path), f"write failed ({out.geterror().strip()})")
        finally:
            out.close()


def _set_attribute(oiio: Any, spec: Any, name: str, value: Any) -> None:
    if isinstance(value, bool):
        spec.attribute(name, int(value))
    elif isinstance(value, int | float | str):
        spec.attribute(name, value)
    elif isinstance(value, np.floating | np.integer):
        spec.attribute(name, value.item())
    else:
        arr = np.asarray(value, dtype=np.float32).ravel()
        spec.attribute(name, oiio.TypeDesc(f"float[{arr.size}]"), tuple(float(v) for v in arr))
