"""The develop: camera RGB -> linear Rec.709 (for EXR) or display sRGB, in a fixed stage order.

A develop is described by two frozen records:

- :class:`DevelopParams`: what the user asks for (white balance, EV, auto-exposure
  percentile, tone map). The same for every image of a batch.
- :class:`DevelopPlan`: what those settings resolve to for *one* image, computed
  once on the host by :func:`plan_develop`: the :class:`ColourTransform` (gains
  and matrix, from the image's DNG colour tags and chosen white) and the linear
  exposure gain (which auto-exposure measures on the image). A plan can be built
  with any colour transform (e.g. LibRaw's matrix for a comparison, or the
  identity for pixels that are linear Rec.709 already).

The stages run in this order (the pixel functions are in :mod:`rawnerf.isp.stages`):

====  ====================  ==============================================  ===========
step  stage                 what                                            outputs
====  ====================  ==============================================  ===========
1     white balance         camera RGB x gains (smallest gain 1)            both
2     highlight clip        saturated pixels -> min(value, 1): blown        display
                            highlights become neutral white
3     colour matrix         white-balanced camera -> linear Rec.709 D65     both
4     exposure              x 2^(EV + BaselineExposure), or with            both
                            auto-exposure x 2^EV / percentile (which then
                            replaces BaselineExposure)
5     tone map              none, Reinhard (luminance) or ACES fit          display
6     clip + sRGB OETF      clip to [0, 1], IEC 61966-2-1 encoding          display
====  ====================  ==============================================  ===========

:func:`develop_linear` applies 1, 3 and 4 and keeps everything else: values above
1 (highlights, unclipped), below 0 (noise below black, out-of-gamut colours);
:func:`develop_display` applies all six. The auto-exposure gain is measured on
the linear image of steps 1 and 3 (no highlight clip), so an EXR and a PNG of the
same plan agree wherever the PNG is not clipped.

Speed: the stages are pointwise, so numpy images are cut into bands of rows run
by a small thread pool (numpy releases the GIL), and scalars and the white
balance are folded into the 3x3 matrix where no stage sits between them (same
numbers, fewer passes over memory). jax arrays are processed whole, with the
same stage functions, so they can be used under ``jax.jit`` with a fixed plan.

Shapes: camera RGB (H, W, 3) float32 linear, 0 = black and 1 = the white level,
as :func:`rawnerf.rawio.bin_bayer` returns it (negatives below black kept); the
saturation mask (H, W) bool; outputs (H, W, 3) float32 (linear or sRGB-encoded
in [0, 1]) or uint8 / uint16 code values.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal

import numpy as np

from ..rawio import Metadata, RawnerfError
from .colour_dng import ColourTransform, as_shot_neutral, colour_transform_from_neutral, daylight_neutral
from .stages import (
    TONEMAPS,
    apply_white_balance,
    array_namespace,
    auto_exposure_gain,
    camera_to_rec709,
    check_pixels,
    clip_highlights,
    exposure_gain,
    gray_world_means,
    linear_to_display_codes,
    linear_to_display_srgb,
)

WhiteBalance = Literal["as-shot", "daylight", "auto", "custom"]
Tonemap = Literal["none", "reinhard", "aces"]

#: Auto-exposure and gray-world statistics are taken on a regular grid of at least this many
#: pixels (the 97th percentile of 3 x 2^17 values is within ~0.05 percentile points).
STATISTICS_PIXELS = 1 << 17
#: numpy bands hold about this many pixels (each float32 temporary about 400 KB).
_BAND_PIXELS = 32768


@dataclasses.dataclass(frozen=True)
class DevelopParams:
    """The user's develop settings (stage order: see :mod:`rawnerf.isp.develop`).

    Attributes:
        white_balance: "as-shot" (the camera's AsShotNeutral; daylight if the file
            has none), "daylight" (CIE D65 through the camera's matrices),
            "auto" (gray world: channel means of the unsaturated pixels) or
            "custom" (``wb_gains``).
        wb_gains: (R, G, B) multipliers of camera RGB for "custom", e.g. (2.1, 1, 1.6).
        ev: exposure offset in stops, applied on top of everything else.
        auto_exposure_percentile: map this percentile of the linear image's values
            to white (97 by default, as RawNeRF); None to use BaselineExposure instead.
        tonemap: global tone map before encoding: "none", "reinhard", "aces".
        tonemap_white: for "reinhard", the luminance that becomes white.
    """

    white_balance: WhiteBalance = "as-shot"
    wb_gains: tuple[float, float, float] | None = None
    ev: float = 0.0
    auto_exposure_percentile: float | None = 97.0
    tonemap: Tonemap = "none"
    tonemap_white: float = 4.0

    def __post_init__(self) -> None:
        if self.white_balance not in ("as-shot", "daylight", "auto", "custom"):
            raise RawnerfError(None, f"unknown white balance {self.white_balance!r}")
        if self.white_balance == "custom":
            gains = np.asarray(self.wb_gains if self.wb_gains is not None else [], dtype=np.float64)
            if gains.shape != (3,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
                raise RawnerfError(
                    None, f"custom white balance needs three positive gains R G B, got {self.wb_gains}"
                )
        elif self.wb_gains is not None:
            raise RawnerfError(None, "white-balance gains are only used with white balance 'custom'")
        if not math.isfinite(self.ev):
            raise RawnerfError(None, f"EV offset {self.ev} must be finite")
        p = self.auto_exposure_percentile
        if p is not None and not (0.0 < p <= 100.0):
            raise RawnerfError(None, f"auto-exposure percentile {p} must be in (0, 100], or None to disable")
        if self.tonemap not in TONEMAPS:
            raise RawnerfError(None, f"unknown tone map {self.tonemap!r} (choose from {', '.join(TONEMAPS)})")
        if not (math.isfinite(self.tonemap_white) and self.tonemap_white > 0):
            raise RawnerfError(None, f"tone-map white {self.tonemap_white} must be positive")


@dataclasses.dataclass(frozen=True, eq=False)
class DevelopPlan:
    """One image's resolved develop: everything the pixel stages need, nothing they compute.

    Attributes:
        colour: white-balance gains and the camera -> linear Rec.709 matrix.
        exposure_gain: linear multiplier of stage 4 (> 0).
        tonemap: stage 5's tone map name (a key of ``stages.TONEMAPS``).
        tonemap_white: its white point (Reinhard).
        exposure: how the gain was chosen, for people.
    """

    colour: ColourTransform
    exposure_gain: float = 1.0
    tonemap: Tonemap = "none"
    tonemap_white: float = 4.0
    exposure: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.exposure_gain) and self.exposure_gain > 0):
            raise RawnerfError(None, f"exposure gain {self.exposure_gain} must be finite and positive")
        if self.tonemap not in TONEMAPS:
            raise RawnerfError(None, f"unknown tone map {self.tonemap!r}")

    def rec709_from_raw_camera(self) -> np.ndarray:
        """(3, 3) float32: steps 1, 3 and 4 in one matrix (un-balanced camera RGB -> exposed Rec.709)."""
        return (self.colour.rec709_from_raw_camera().astype(np.float64) * self.exposure_gain).astype(np.float32)

    def rec709_from_balanced_camera(self) -> np.ndarray:
        """(3, 3) float32: steps 3 and 4 in one matrix (white-balanced camera -> exposed Rec.709)."""
        return (self.colour.rec709_from_camera.astype(np.float64) * self.exposure_gain).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        """JSON-ready summary (EXR header, logs)."""
        return {
            "colour": self.colour.describe(),
            "exposure_gain": float(self.exposure_gain),
            "exposure": self.exposure,
            "tonemap": self.tonemap,
            "tonemap_white": float(self.tonemap_white),
        }


def _statistics_view(rgb: Any, saturated: Any | None) -> tuple[Any, Any | None]:
    """A regular-grid subsample of about STATISTICS_PIXELS pixels (the whole image if smaller)."""
    if rgb.ndim != 3:
        return rgb, saturated
    step = max(1, int(math.sqrt(rgb.shape[0] * rgb.shape[1] / STATISTICS_PIXELS)))
    if step == 1:
        return rgb, saturated
    return rgb[::step, ::step], None if saturated is None else saturated[::step, ::step]


def choose_colour_transform(
    camera_rgb: Any,
    metadata: Metadata,
    params: DevelopParams,
    *,
    saturated: Any | None = None,
    source: str = "<array>",
) -> ColourTransform:
    """The DNG-spec :class:`ColourTransform` for ``params.white_balance`` on this image.

    Args:
        camera_rgb: (H, W, 3) float32 linear camera RGB (only read for "auto").
        metadata: the capture's colour tags and as-shot white.
        params: the develop settings.
        saturated: (H, W) bool, pixels "auto" leaves out.
        source: the image's file, for error messages.

    Raises:
        RawnerfError: no usable colour matrix, a neutral with a zero or negative
            channel (e.g. gray world on a channel whose mean is <= 0).
    """
    mode = params.white_balance
    if mode == "as-shot":
        neutral = as_shot_neutral(metadata, source)
        label = "as-shot"
        if neutral is None:
            neutral, label = daylight_neutral(metadata, source), "daylight (the file has no as-shot white)"
    elif mode == "daylight":
        neutral, label = daylight_neutral(metadata, source), "daylight (D65)"
    elif mode == "auto":
        sample, sample_mask = _statistics_view(camera_rgb, saturated)
        means = np.asarray(gray_world_means(sample, sample_mask), dtype=np.float64)
        if not (np.all(np.isfinite(means)) and np.all(means > 0)):
            raise RawnerfError(
                source,
                f"gray-world white balance impossible: channel means {means.round(6).tolist()} are not all positive",
            )
        neutral, label = means / means[1], "auto (gray world)"
    else:
        gains = np.asarray(params.wb_gains, dtype=np.float64)
        neutral, label = 1.0 / gains, f"custom gains {gains.round(4).tolist()}"
    return colour_transform_from_neutral(metadata, neutral, white_balance=label, source=source)


def plan_develop(
    camera_rgb: Any,
    metadata: Metadata | None,
    params: DevelopParams,
    *,
    saturated: Any | None = None,
    colour: ColourTransform | None = None,
    source: str = "<array>",
) -> DevelopPlan:
    """Resolves ``params`` for one image: colour transform and exposure gain (host side).

    Args:
        camera_rgb: (H, W, 3) float32 linear camera RGB (or linear Rec.709 with
            ``colour=ColourTransform.identity()``), numpy or jax.
        metadata: the capture's metadata; only BaselineExposure is read when
            ``colour`` is given, and it may then be None.
        params: the develop settings.
        saturated: (H, W) bool saturation mask (gray world leaves these pixels out).
        colour: use this colour transform instead of the DNG one for the metadata
            (a comparison with another converter's matrix, or identity).
        source: the image's file, for error messages.

    Raises:
        RawnerfError: NaN/Inf or wrongly shaped pixels, unusable colour metadata.
    """
    check_pixels(camera_rgb, source)
    if colour is None:
        if metadata is None:
            raise RawnerfError(source, "no metadata to derive the colour transform from")
        colour = choose_colour_transform(camera_rgb, metadata, params, saturated=saturated, source=source)
    baseline = 0.0 if metadata is None else float(metadata.baseline_exposure)
    if params.auto_exposure_percentile is None:
        gain = exposure_gain(params.ev, baseline)
        how = f"EV {params.ev:+g} + BaselineExposure {baseline:+g}"
    else:
        sample, _ = _statistics_view(camera_rgb, None)
        unit = DevelopPlan(colour=colour)
        auto = float(auto_exposure_gain(develop_linear(sample, unit), params.auto_exposure_percentile))
        gain = auto * exposure_gain(params.ev)
        how = f"auto: percentile {params.auto_exposure_percentile:g} -> white (x{auto:.4g}), EV {params.ev:+g}"
    return DevelopPlan(
        colour=colour, exposure_gain=gain, tonemap=params.tonemap, tonemap_white=params.tonemap_white, exposure=how
    )


def _map_row_bands(fn: Callable[..., Any], out_dtype: Any, rgb: Any, saturated: Any | None) -> Any:
    """``fn(rgb, saturated)`` for a pointwise ``fn``: numpy in parallel row bands, jax whole.

    numpy bands are small (about _BAND_PIXELS pixels, ~400 KB per float32
    temporary): blocks that size are reused from malloc's free lists, while
    multi-MB ones are mapped fresh from the kernel each time and every page
    faults on first touch, which measured 2-3x slower on this VM. Each thread
    walks a contiguous block of rows band by band.
    """
    if saturated is not None and tuple(saturated.shape) != tuple(rgb.shape[:-1]):
        raise RawnerfError(
            None, f"saturation mask shape {tuple(saturated.shape)} does not match image {tuple(rgb.shape)}"
        )
    if array_namespace(rgb) is not np or rgb.ndim != 3:
        return fn(rgb, saturated)
    h, w = rgb.shape[:2]
    rows = max(1, _BAND_PIXELS // max(w, 1))
    if h <= rows:
        return fn(rgb, saturated)
    out = np.empty(rgb.shape, dtype=out_dtype)

    def run(first: int, last: int) -> None:
        for a in range(first, last, rows):
            b = min(a + rows, last)
            out[a:b] = fn(rgb[a:b], None if saturated is None else saturated[a:b])

    threads = min(os.cpu_count() or 1, 8)
    # A few blocks per thread, so a thread slowed by other work does not hold up the rest.
    n_blocks = min(max(1, h // rows), 4 * threads)
    edges = [round(h * i / n_blocks) for i in range(n_blocks + 1)]
    blocks = [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    if threads == 1 or len(blocks) == 1:
        run(0, h)
    else:
        with ThreadPoolExecutor(threads) as pool:
            for job in [pool.submit(run, a, b) for a, b in blocks]:
                job.result()
    return out


def _linear_stages(plan: DevelopPlan) -> Callable[[Any, Any], Any]:
    matrix = plan.rec709_from_raw_camera()

    def stages(rgb: Any, saturated: Any | None) -> Any:
        return camera_to_rec709(rgb, matrix)

    return stages


def _display_stages(
    plan: DevelopPlan, encode: Callable[[Any], Any] = linear_to_display_srgb
) -> Callable[[Any, Any], Any]:
    """Steps 1-6 for one band; ``encode`` is step 6 (to float sRGB, or fused with quantisation)."""
    gains = plan.colour.wb_gains
    level = float(np.min(gains))
    folded = plan.rec709_from_raw_camera()
    balanced = plan.rec709_from_balanced_camera()
    tonemap = TONEMAPS[plan.tonemap]
    white = plan.tonemap_white

    def stages(rgb: Any, saturated: Any | None) -> Any:
        x = camera_to_rec709(rgb, folded)
        if saturated is not None:
            x = _with_clipped_highlights(x, rgb, saturated, gains, level, balanced)
        return encode(tonemap(x, white))

    return stages


def _with_clipped_highlights(
    x: Any, rgb: Any, saturated: Any, gains: np.ndarray, level: float, balanced: np.ndarray
) -> Any:
    """``x`` (steps 1, 3, 4 folded) with the saturated pixels redone through step 2.

    Same numbers as running steps 1-4 one by one on every pixel; numpy redoes only
    the (usually few) saturated pixels, jax computes both and selects.
    """
    xp = array_namespace(rgb)
    if xp is np:
        if not saturated.any():
            return x
        where = np.nonzero(saturated)
        if where[0].size:
            x = x.copy()
            clipped = np.minimum(apply_white_balance(rgb[where], gains), np.float32(level))
            x[where] = camera_to_rec709(clipped, balanced)
        return x
    clipped = clip_highlights(apply_white_balance(rgb, gains), saturated, level)
    return xp.where(saturated[..., None], camera_to_rec709(clipped, balanced), x)


def develop_linear(camera_rgb: Any, plan: DevelopPlan) -> Any:
    """Steps 1, 3, 4: (H, W, 3) float32 camera RGB -> (H, W, 3) float32 linear Rec.709, unclipped.

    Values above 1 (highlights, including clipped sensor sites as they are) and
    below 0 (noise under black, out-of-gamut colours) are kept: this is the EXR
    output and the space NeRF renders live in.
    """
    return _map_row_bands(_linear_stages(plan), np.float32, camera_rgb, None)


def develop_display(camera_rgb: Any, plan: DevelopPlan, saturated: Any | None = None) -> Any:
    """All six steps: (H, W, 3) float32 camera RGB -> (H, W, 3) float32 sRGB-encoded in [0, 1].

    Args:
        camera_rgb: (H, W, 3) float32 linear camera RGB.
        plan: from :func:`plan_develop`.
        saturated: (H, W) bool; without it step 2 is skipped (renders have no clipped sites).
    """
    return _map_row_bands(_display_stages(plan), np.float32, camera_rgb, saturated)


def develop_display_codes(camera_rgb: Any, plan: DevelopPlan, bits: int, saturated: Any | None = None) -> Any:
    """:func:`develop_display` quantised to ``bits`` (8 -> uint8, 16 -> uint16) code values, (H, W, 3)."""
    if bits not in (8, 16):
        raise RawnerfError(None, f"bit depth {bits} is not supported (8 or 16)")
    stages = _display_stages(plan, lambda x: linear_to_display_codes(x, bits))
    return _map_row_bands(stages, np.uint8 if bits == 8 else np.uint16, camera_rgb, saturated)
