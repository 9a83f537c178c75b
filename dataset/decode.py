"""Decoding one frame of a capture: raw -> binned float16 slot of the dataset, lint, SfM proxy.

This runs in worker processes, so everything it needs travels in a small
:class:`DecodeJob` and everything it returns is a plain :class:`DecodedFrame`;
pixels go straight into the dataset's memory-mapped arrays, never through the
process pipe. :func:`read_mask` reads one frame's object mask (for ``--masks``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ..rawio import Limits, RawnerfError, bin_bayer, read_exr, read_raw, sha256_of

#: A frame whose mean binned signal is below this fraction of white is "very dark".
DARK_MEAN = 0.01
#: A frame with more than this fraction of saturated pixels is flagged.
SATURATED_FRACTION = 0.02
#: The largest finite float16, the dataset's pixel type.
FLOAT16_MAX = float(np.finfo(np.float16).max)


@dataclasses.dataclass(frozen=True)
class DecodeJob:
    index: int  # slot in the dataset arrays
    source: str  # the input file
    kind: str  # "raw" or "exr"
    images_path: str  # (N, H, W, 3) float16 .npy to write into
    saturated_path: str  # (N, H, W) bool .npy
    shape: tuple[int, int]  # expected binned (H, W)
    proxy_path: str | None  # where to write the 8-bit SfM proxy, None for none
    proxy_max_side: int
    exposure_time_s: float | None  # override for files without ExposureTime
    limits: Limits = Limits()  # file size and declared dimensions refused before decoding


@dataclasses.dataclass(frozen=True)
class DecodedFrame:
    index: int
    source: str
    error: str | None = None
    sha256: str = ""
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    cfa_pattern: str = ""
    black_level: list[list[float]] = dataclasses.field(default_factory=list)
    white_level: float = 0.0
    mean_signal: float = 0.0  # mean binned value, fraction of white
    saturated_fraction: float = 0.0
    problems: tuple[str, ...] = ()
    decode_s: float = 0.0


def load_linear(job: DecodeJob) -> tuple[np.ndarray, np.ndarray, dict[str, Any], str, list[list[float]], float]:
    """The frame as (H, W, 3) float32 linear RGB, (H, W) saturation, and its layout."""
    if job.kind == "exr":
        rgb, attrs = read_exr(job.source, limits=job.limits)
        exposure = job.exposure_time_s or _positive(attrs.get("ExposureTime"))
        meta = {"exposure_time_s": exposure, "iso": _positive(attrs.get("rawnerf:iso")),
                "f_number": _positive(attrs.get("FNumber")), "matrix_source": "none"}  # fmt: skip
        return rgb, np.zeros(rgb.shape[:2], bool), meta, "", [], 0.0
    raw = read_raw(job.source, exposure_time_s=job.exposure_time_s, limits=job.limits)
    raw.metadata.require_exposure_time(job.source)
    rgb, sat = bin_bayer(raw)
    return rgb, sat, raw.metadata.to_json(), raw.cfa_pattern, raw.black_level.tolist(), raw.white_level


def _positive(value: Any) -> float | None:
    """A header attribute as a positive finite float; None when absent or garbage (a damaged header)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def decode_frame(job: DecodeJob) -> DecodedFrame:
    """Decodes ``job.source`` into slot ``job.index``; errors are returned, not raised."""
    import time

    t0 = time.perf_counter()
    try:
        rgb, sat, meta, pattern, black, white = load_linear(job)
        if meta.get("exposure_time_s") is None:
            raise RawnerfError(job.source, "no exposure time; supply it with --exposure-time SECONDS")
        if rgb.shape[:2] != tuple(job.shape):
            raise RawnerfError(
                job.source, f"binned size {rgb.shape[1]}x{rgb.shape[0]} differs from the capture's {job.shape[1]}x{job.shape[0]}"
            )
        problems = []
        overflow = int(np.count_nonzero(np.abs(rgb) > FLOAT16_MAX))
        if overflow:
            # An HDR EXR can hold values float16 cannot: clip them to its largest, and say so.
            problems.append(f"{overflow} values beyond the float16 range clipped to +-{FLOAT16_MAX:g}")
            rgb = np.clip(rgb, -FLOAT16_MAX, FLOAT16_MAX)
        images = np.load(job.images_path, mmap_mode="r+", allow_pickle=False)
        saturated = np.load(job.saturated_path, mmap_mode="r+", allow_pickle=False)
        images[job.index] = rgb.astype(np.float16)
        saturated[job.index] = sat
        images.flush()
        saturated.flush()
        del images, saturated
        if job.proxy_path is not None:
            from ..poses.proxies import (
                proxy_from_linear,
                white_balance_gains,
                write_proxy,
            )

            neutral = meta.get("as_shot_neutral")
            gains = white_balance_gains(np.asarray(neutral, np.float32)) if neutral is not None else None
            write_proxy(job.proxy_path, proxy_from_linear(rgb, gains, max_size=job.proxy_max_side))
        mean = float(np.mean(rgb, dtype=np.float32))
        sat_frac = float(np.mean(sat, dtype=np.float32))
        if mean < DARK_MEAN:
            problems.append(f"very dark (mean {100 * mean:.2g}% of white)")
        if sat_frac > SATURATED_FRACTION:
            problems.append(f"{100 * sat_frac:.1f}% saturated")
        return DecodedFrame(
            index=job.index,
            source=job.source,
            sha256=sha256_of(job.source),
            metadata=meta,
            cfa_pattern=pattern,
            black_level=black,
            white_level=white,
            mean_signal=mean,
            saturated_fraction=sat_frac,
            problems=tuple(problems),
            decode_s=time.perf_counter() - t0,
        )
    except RawnerfError as exc:
        return DecodedFrame(index=job.index, source=job.source, error=exc.reason, decode_s=time.perf_counter() - t0)
    except MemoryError:
        return DecodedFrame(index=job.index, source=job.source, error="out of memory while decoding")


def probe_shape(path: Path, kind: str, exposure_time_s: float | None, limits: Limits = Limits()) -> tuple[int, int]:
    """The binned (H, W) of one frame, for sizing the dataset arrays."""
    if kind == "exr":
        rgb, _ = read_exr(path, limits=limits)
        return int(rgb.shape[0]), int(rgb.shape[1])
    raw = read_raw(path, exposure_time_s=exposure_time_s, limits=limits)
    return raw.shape[0] // 2, raw.shape[1] // 2


#: Mask files accepted by :func:`read_mask` (any case), by the format their content reads as.
MASK_SUFFIXES = frozenset({".png", ".tif", ".tiff", ".jpg", ".jpeg"})
_MASK_FORMATS = {"png": "PNG", "tiff": "TIFF", "jpeg": "JPEG"}


def read_mask(path: str | Path, shape: tuple[int, int], full_resolution: bool, limits: Limits = Limits()) -> np.ndarray:
    """One object mask as (H, W) float32, the fraction of each binned pixel that is the object, in [0, 1].

    The rule: a pixel is the object where any colour channel is nonzero (grey, or
    R, G or B), unless an alpha channel says it is fully transparent (alpha 0).
    Any bit depth reads (8 and 16-bit integers, float TIFFs); for JPEG, which is
    lossy and leaves faint non-zero ringing in a black background, a colour value
    of at least half of full scale counts instead. Pixels are used as stored: an
    EXIF orientation tag is ignored, exactly as ingest stores the raws' pixels in
    the sensor's orientation.

    Args:
        shape: the dataset's binned (H, W). A mask of that size gives 0 or 1 per
            pixel; with ``full_resolution`` (raw captures) a mask of the raw active
            area, (2H or 2H + 1, 2W or 2W + 1), is reduced by the 2x2 mean, as
            :func:`rawnerf.rawio.bin_bayer` reduces the mosaic (an odd last row or
            column dropped).

    Raises:
        RawnerfError: a missing, empty, oversized, damaged or truncated file, not a
            PNG/TIFF/JPEG, NaN in a float mask, or a size that fits neither resolution.
    """
    import OpenImageIO as oiio

    from ..rawio import input_file_size
    from ..rawio.exr import oiio_message

    path = str(path)
    input_file_size(path, limits, "a mask image")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        message = oiio_message(oiio.geterror(), path)
        raise RawnerfError(path, f"unreadable mask image ({message or 'unknown format'}); expected a PNG, TIFF or JPEG")
    try:
        kind = _MASK_FORMATS.get(inp.format_name())
        if kind is None:
            raise RawnerfError(path, f"mask reads as {inp.format_name()}; expected a PNG, TIFF or JPEG")
        spec = inp.spec()
        limits.check_dimensions(path, spec.width, spec.height, "mask")
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.UNKNOWN)  # native type: 16-bit stays 16-bit
        if pixels is None:
            message = oiio_message(inp.geterror(), path)
            raise RawnerfError(path, f"damaged or truncated {kind} mask ({message or 'read failed'})")
        alpha = spec.alpha_channel
    finally:
        inp.close()
        oiio.geterror()  # clear anything pending, or OpenImageIO prints it at exit
    pixels = np.asarray(pixels).reshape(spec.height, spec.width, spec.nchannels)
    if pixels.dtype.kind == "f" and not np.all(np.isfinite(pixels)):
        raise RawnerfError(path, "mask holds NaN or Inf values")
    colour = [c for c in range(spec.nchannels) if c != alpha][:3]
    if not colour:
        raise RawnerfError(path, "mask has only an alpha channel; expected grey or RGB")
    if kind == "JPEG":
        inside = np.any(pixels[..., colour] >= 128, axis=-1)  # JPEGs are 8-bit
    else:
        inside = np.any(pixels[..., colour] != 0, axis=-1)
    if alpha >= 0:
        inside &= pixels[..., alpha] != 0
    h, w = shape
    if inside.shape == (h, w):
        return inside.astype(np.float32)
    rows, cols = inside.shape
    if full_resolution and rows // 2 == h and cols // 2 == w:
        tiles = inside[: 2 * h, : 2 * w].reshape(h, 2, w, 2)
        return np.count_nonzero(tiles, axis=(1, 3)).astype(np.float32) * np.float32(0.25)
    expected = f"{w}x{h} (the images)"
    if full_resolution:
        expected = f"{w}x{h} (the binned images) or {2 * w}x{2 * h} (the raw active area)"
    hint = ""
    if (cols, rows) in ((h, w), (2 * h, 2 * w)):
        hint = (
            "; it looks rotated by 90 degrees: masks must follow the raws' stored pixel orientation "
            "(EXIF orientation is not applied)"
        )
    raise RawnerfError(path, f"mask is {cols}x{rows}, expected {expected}{hint}")
