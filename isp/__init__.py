"""The image signal processor: camera RGB -> linear Rec.709 HDR or display sRGB, the DNG way.

This is appendix D of the RawNeRF paper (white balance, colour matrix, exposure,
sRGB gamma) done as the DNG specification defines it, plus highlight handling
and an optional tone map:

- :mod:`~rawnerf.isp.colour_dng`: host-side float64 maths from a camera's colour
  tags (ColorMatrix1/2 interpolated in mired by the white's CCT, ForwardMatrix,
  CameraCalibration, AnalogBalance, Bradford adaptation) to a
  :class:`ColourTransform` (gains + one 3x3 matrix, float32), once per image.
- :mod:`~rawnerf.isp.stages`: the pixel stages, pure functions of numpy or
  jax.numpy arrays, so NeRF renders go through the very same code.
- :mod:`~rawnerf.isp.develop`: :class:`DevelopParams` (the user's settings),
  :func:`plan_develop` (-> :class:`DevelopPlan`, one image's resolved constants)
  and :func:`develop_linear` / :func:`develop_display`, in a documented stage order.
- :mod:`~rawnerf.isp.output`: :func:`write_developed`, format by suffix (.png 8/16
  bit, .jpg, .tif 16 bit, .exr linear half/float with Rec.709 chromaticities).
- :mod:`~rawnerf.isp.inputs`: classifying and loading inputs (raw files, EXRs, folders).

Naming and shape conventions for the whole package:

- Images are (H, W, 3) (or (..., 3)) float32. "camera RGB" is the sensor's own
  space, linear, normalised so 0 is black and 1 the white level (negatives below
  black are kept); "linear Rec.709" has sRGB primaries and a D65 white, 1.0 being
  the clipping point of a neutral; "sRGB" is encoded (IEC 61966-2-1) in [0, 1].
- Saturation masks are (H, W) bool, True where any sensor site of the pixel clipped.
- Matrices are (3, 3) float32 with rows as output channels, named
  ``b_from_a`` (applied as ``b = M @ a``); they are computed in float64 on the host
  and cast once. Pixel paths never promote to float64.
- Gains are (3,) float32 for R, G, B; exposure gains are scalars.
- Bad input raises :class:`rawnerf.rawio.RawnerfError`, naming the file.
"""

from .colour_dng import (
    ColourTransform,
    colour_transform_from_matrix,
    colour_transform_from_neutral,
    daylight_neutral,
    white_xy_from_neutral,
)
from .develop import (
    DevelopParams,
    DevelopPlan,
    choose_colour_transform,
    develop_display,
    develop_display_codes,
    develop_linear,
    plan_develop,
)
from .inputs import LoadedInput, classify_input, expand_inputs, load_input
from .output import OutputOptions, output_format, write_developed, write_display_image
from .png import encode_png
from .stages import (
    TONEMAPS,
    apply_exposure,
    apply_white_balance,
    auto_exposure_gain,
    camera_to_rec709,
    clip_highlights,
    exposure_gain,
    gray_world_means,
    linear_to_display_codes,
    linear_to_display_srgb,
    linear_to_srgb,
    orient,
    quantize,
    srgb_to_linear,
    tonemap_aces,
    tonemap_reinhard,
)

__all__ = [
    "TONEMAPS",
    "ColourTransform",
    "DevelopParams",
    "DevelopPlan",
    "LoadedInput",
    "OutputOptions",
    "apply_exposure",
    "apply_white_balance",
    "auto_exposure_gain",
    "camera_to_rec709",
    "choose_colour_transform",
    "classify_input",
    "clip_highlights",
    "colour_transform_from_matrix",
    "colour_transform_from_neutral",
    "daylight_neutral",
    "develop_display",
    "develop_display_codes",
    "develop_linear",
    "encode_png",
    "expand_inputs",
    "exposure_gain",
    "gray_world_means",
    "linear_to_display_codes",
    "linear_to_display_srgb",
    "linear_to_srgb",
    "load_input",
    "orient",
    "output_format",
    "plan_develop",
    "quantize",
    "srgb_to_linear",
    "tonemap_aces",
    "tonemap_reinhard",
    "white_xy_from_neutral",
    "write_developed",
    "write_display_image",
]
