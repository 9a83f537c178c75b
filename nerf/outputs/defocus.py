"""Synthetic defocus of a trained run's renders: the lens options, and a fast depth-aware preview.

Two ways to render a thin lens (:class:`rawnerf.nerf.model.lens.ThinLens`, in the
normalised scene units of the run's depth renders):

- ``rays``: the field traced through S points of the lens per pixel and the
  radiance averaged in linear HDR (:func:`rawnerf.nerf.model.images.make_image_renderer`
  with ``lens``), as RawNeRF renders it: occlusion, bokeh of highlights and the
  blur of what a foreground hides are all exact, for S x the cost of a render;
- ``preview``: the pinhole render blurred by :func:`defocus_preview` from its own
  depth map, a layered scatter of discs in linear HDR (about the cost of a few
  FFTs; it cannot see behind foreground edges, and blurred foreground edges are
  filled from the background beside them).

The circle of confusion. A pixel's lens rays leave the lens point a (|a| <= R, in
the lens plane) and meet at the pixel's point on the focus plane z = D. A surface
point X at depth z on the pixel's centre ray is seen by the ray from a through X;
that ray crosses the focus plane at a + (X - a) D / z, which projects through the
lens centre to the image point f X / z + f a (1/D - 1/z) (f in pixels). Over the
aperture the point spreads into a disc of radius

    c = f_px R |1/z - 1/D|   pixels,

0 on the focus plane, growing linearly in inverse depth (disparity) on either side
and bounded by f_px R / D behind it. The disc is uniform, the aperture being a
uniformly open circle (:func:`rawnerf.nerf.model.lens.lens_offsets`).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from ...poses.cameras import Intrinsics, Similarity
from ..model.lens import ThinLens

DefocusMethod = Literal["rays", "preview"]
#: The preview blurs at most this many depth layers (its cost is one FFT blur per layer).
MAX_LAYERS = 24
#: Auto-focus reads the depth of the middle fifth of the frame in each direction.
AUTOFOCUS_SHARE = 0.2


@dataclasses.dataclass(frozen=True)
class DefocusOptions:
    """A thin lens for a run's renders: ``aperture_radius`` and ``focus_distance`` in normalised
    scene units (the depth EXRs' units); ``focus_distance`` None focuses on the first view's
    centre (:func:`autofocus_depth`) for every view; ``samples``: lens rays per pixel for
    ``method`` "rays"."""

    aperture_radius: float
    focus_distance: float | None = None
    samples: int = 16
    method: DefocusMethod = "rays"

    def lens(self, focus_distance: float) -> ThinLens:
        return ThinLens(focus_distance, self.aperture_radius, self.samples)


def circle_of_confusion(depth: np.ndarray, lens: ThinLens, focal_px: float) -> np.ndarray:
    """Signed circle-of-confusion radius (pixels), f R (1/D - 1/z): > 0 behind the focus
    plane, < 0 in front of it, 0 on it (see the module docstring).

    Args:
        depth: (...) camera depth z, the lens's units; 0, negative or non-finite is
            taken as infinitely far (the largest blur behind the plane).
        focal_px: the focal length in pixels.
    """
    z = np.asarray(depth, np.float64)
    inv = np.where(np.isfinite(z) & (z > 0), 1.0 / np.where(z > 0, z, 1.0), 0.0)
    return (focal_px * lens.aperture_radius * (1.0 / lens.focus_distance - inv)).astype(np.float32)


def largest_coc(lens: ThinLens, intrinsics: Intrinsics, near: float, far: float) -> float:
    """The largest circle-of-confusion radius (pixels, along x) of any depth in [near, far]."""
    c = circle_of_confusion(np.array([near, far], np.float64), lens, intrinsics.fx)
    return float(np.max(np.abs(c)))


def depth_span(depth: np.ndarray) -> tuple[float, float]:
    """The 1st and 99th percentile of a depth map's finite positive values (a view's depth range)."""
    z = np.asarray(depth, np.float64)
    z = z[np.isfinite(z) & (z > 0)]
    if z.size == 0:
        return 1.0, 1.0
    return float(np.percentile(z, 1)), float(np.percentile(z, 99))


def autofocus_depth(depth: np.ndarray) -> float:
    """The median depth of the frame's centre (the middle :data:`AUTOFOCUS_SHARE` of each side):
    (H, W) camera depth -> the focus distance, the same units."""
    h, w = depth.shape
    dh, dw = max(1, int(round(h * AUTOFOCUS_SHARE / 2))), max(1, int(round(w * AUTOFOCUS_SHARE / 2)))
    centre = np.asarray(depth[h // 2 - dh : h // 2 + dh, w // 2 - dw : w // 2 + dw], np.float64)
    z = centre[np.isfinite(centre) & (centre > 0)]
    if z.size == 0:
        raise ValueError("no finite depth at the centre of the view to focus on")
    return float(np.median(z))


def disc_kernel(rx: float, ry: float, supersample: int = 4) -> np.ndarray:
    """(2 ceil(ry) + 1, 2 ceil(rx) + 1) float64 uniform elliptical disc of radii (rx, ry) pixels,
    each pixel weighted by the share of it inside (``supersample``^2 points a pixel), summing to 1.
    Radii under half a pixel give the one-pixel kernel (no blur)."""
    if rx < 0.5 and ry < 0.5:
        return np.ones((1, 1))
    hx, hy = int(np.ceil(rx)), int(np.ceil(ry))
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    x = (np.arange(-hx, hx + 1)[:, None] + sub[None, :]).ravel()
    y = (np.arange(-hy, hy + 1)[:, None] + sub[None, :]).ravel()
    inside = (x[None, :] / max(rx, 0.5)) ** 2 + (y[:, None] / max(ry, 0.5)) ** 2 <= 1.0
    k = inside.reshape(2 * hy + 1, supersample, 2 * hx + 1, supersample).mean(axis=(1, 3))
    return k / k.sum()


def defocus_preview(rgb: np.ndarray, depth: np.ndarray, lens: ThinLens, intrinsics: Intrinsics,
                    max_layers: int = MAX_LAYERS) -> np.ndarray:  # fmt: skip
    """A depth-aware thin-lens blur of a pinhole render: (H, W, 3) float32 linear radiance.

    Each pixel is scattered as a uniform disc of its circle of confusion
    (:func:`circle_of_confusion`, radii fx and fy apart for non-square pixels) in
    linear HDR, so a highlight keeps its energy and blooms into a bokeh disc. Pixels
    are grouped into at most ``max_layers`` layers of equal signed blur (one pixel of
    radius apart, or wider when the range needs more layers); within a layer the
    scatter is a convolution of its premultiplied radiance and coverage with the
    layer's disc. Layers are composited far to near ("over", the layer's blurred
    coverage as its alpha), and the result divided by the composited coverage, so
    what a foreground disc covers beyond the foreground's own pixels is filled with
    the nearest background layers' light, renormalised, instead of going dark.

    Args:
        rgb: (H, W, 3) float32 linear radiance of the pinhole render.
        depth: (H, W) its camera depth (the lens's units; non-finite or <= 0: infinitely far).
        lens: focus distance and aperture radius (``samples`` is not used).
        intrinsics: the render's, for the focal length in pixels.
    """
    from scipy.signal import fftconvolve

    rgb = np.asarray(rgb, np.float32)
    h, w = depth.shape
    coc = circle_of_confusion(depth, lens, intrinsics.fx)
    lo, hi = float(coc.min()), float(coc.max())
    if max(abs(lo), abs(hi)) < 0.5:
        return rgb.copy()
    layers = int(min(max_layers, max(1, np.ceil(hi - lo) + 1)))
    edges = np.linspace(lo, hi, layers + 1)
    index = np.clip(np.searchsorted(edges, coc, side="right") - 1, 0, layers - 1)
    aspect = intrinsics.fy / intrinsics.fx
    out = np.zeros((h, w, 3), np.float64)
    cover = np.zeros((h, w), np.float64)
    # Largest signed blur first: the farthest layer (1/z smallest), then nearer ones over it.
    for layer in range(layers - 1, -1, -1):
        mask = index == layer
        if not mask.any():
            continue
        r = abs(0.5 * (edges[layer] + edges[layer + 1]))
        kernel = disc_kernel(r, r * aspect)
        stack = np.concatenate([rgb * mask[..., None], mask[..., None].astype(np.float32)], axis=-1).astype(np.float64)
        if kernel.size > 1:
            stack = fftconvolve(stack, kernel[..., None], mode="same", axes=(0, 1))
        alpha = np.clip(stack[..., 3], 0.0, 1.0)
        out = stack[..., :3] + (1.0 - alpha)[..., None] * out
        cover = alpha + (1.0 - alpha) * cover
    return (out / np.maximum(cover, 1e-6)[..., None]).astype(np.float32)


def scene_lens(lens_m: ThinLens, normalisation: Similarity) -> ThinLens:
    """A lens given in the pose source's units (metres for a synthetic capture's true poses) in the
    dataset's normalised scene units: the normalisation ``scene_from_source`` scales every length,
    depths and the lens radius alike, by its ``scale`` (its rotation and shift move no depth)."""
    return lens_m.scaled(normalisation.scale)
