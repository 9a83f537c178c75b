"""A thin lens in front of the pinhole cameras: rays over the aperture, for synthetic defocus.

A camera model like :mod:`.cameras`', so both the synthetic capture's truth
(:mod:`rawnerf.synth.render`) and the field's renderer (:mod:`rawnerf.nerf.model.images`,
through :mod:`rawnerf.nerf.model.lens`) sample the same lens without either package
reaching above its layer.

RawNeRF renders depth of field by tracing each pixel through many points of a thin
lens and averaging the radiance in linear HDR, so a highlight far out of focus
spreads its energy over a disc of confusion (a bokeh disc) instead of clipping to a
blurred white. The conventions are :mod:`rawnerf.nerf.model.rays`' (OpenGL axes;
directions with camera-space z = -1, so a ray parameter t is the camera depth z):

- ``focus_distance`` D: the camera depth of the plane in focus, in the units of the
  rays (for a trained run, the normalised scene units of its depth renders);
- ``aperture_radius`` R: the lens radius, the same units;
- a lens sample (x, y) in the unit disk puts the ray's origin at
  ``o + R (x right + y up)`` on the lens plane (right, up: the camera's world axes)
  and aims it at the pixel's point on the focus plane, ``o + D d``. Every ray of a
  pixel meets there, so a surface at depth D renders sharp, and one at depth z is
  spread over a disc of radius ``f_px R |1/z - 1/D|`` pixels
  (:func:`rawnerf.nerf.outputs.defocus.circle_of_confusion`).

Everything here works on numpy or jax arrays alike (:func:`rawnerf.isp.stages.array_namespace`),
so the synthetic truth (:mod:`rawnerf.synth.render`) samples the lens exactly as the
field's renderer does, without importing JAX.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..isp.stages import array_namespace

#: The golden angle (rad): successive spiral samples turn by it, so no two line up radially.
GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))


@dataclasses.dataclass(frozen=True)
class ThinLens:
    """A thin lens: where it focuses, how wide it is, and how many rays sample it per pixel.

    ``focus_distance``: camera depth z of the plane in focus (> 0); ``aperture_radius``:
    the lens radius (>= 0; 0 is a pinhole), both in the units of the rays;
    ``samples``: rays per pixel (per sensor site) over the aperture.
    """

    focus_distance: float
    aperture_radius: float
    samples: int = 16

    def __post_init__(self) -> None:
        if not (np.isfinite(self.focus_distance) and self.focus_distance > 0):
            raise ValueError(f"focus distance must be a positive number, got {self.focus_distance}")
        if not (np.isfinite(self.aperture_radius) and self.aperture_radius >= 0):
            raise ValueError(f"aperture radius must be 0 or more, got {self.aperture_radius}")
        if self.samples < 1:
            raise ValueError(f"lens samples must be at least 1, got {self.samples}")

    def scaled(self, scale: float) -> ThinLens:
        """The same lens in units ``scale`` x as large (e.g. metres -> a dataset's scene units)."""
        return dataclasses.replace(self, focus_distance=self.focus_distance * scale, aperture_radius=self.aperture_radius * scale)


def lens_offsets(samples: int) -> np.ndarray:
    """(S, 2) float32 points (x, y) over the unit disk: a point-symmetric Vogel (sunflower) spiral.

    For even S, S / 2 spiral points, point k at radius sqrt((k + 1/2) / (S / 2)) and
    angle k x the golden angle, and their mirror images through the centre; an odd S
    is one spiral of S points. The square-root radii give every sample an equal area
    of the disk (a uniform aperture, as a circular stop lets light through), and the
    golden angle keeps any count evenly spread with no two samples lined up, so a
    small S gives a smooth disc rather than the rings or grid artefacts of polar or
    square patterns. The mirror pairs put the mean exactly at the centre (a lone
    spiral's is off by O(1/S)), so out-of-focus content is blurred in place, not
    shifted against the pinhole render and its depth map. Deterministic: renders
    repeat exactly, and the synthetic truth and the field's renderer share the
    pattern. S = 1 is the lens centre (a pinhole).
    """
    if samples < 1:
        raise ValueError(f"lens samples must be at least 1, got {samples}")
    if samples == 1:
        return np.zeros((1, 2), np.float32)
    m = samples // 2 if samples % 2 == 0 else samples
    k = np.arange(m, dtype=np.float64)
    r = np.sqrt((k + 0.5) / m)
    theta = k * GOLDEN_ANGLE
    points = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=-1)
    if m != samples:
        points = np.concatenate([points, -points])
    return points.astype(np.float32)


def thin_lens_rays(
    origins: Any, directions: Any, world_from_cam: Any, lens_xy: Any, focus_distance: Any, aperture_radius: Any
) -> tuple[Any, Any]:
    """Pinhole rays -> the rays through lens points ``lens_xy`` that meet on the focus plane.

    Args:
        origins, directions: (..., 3) float32 world pinhole rays, directions with
            camera-space z = -1 (as :func:`rawnerf.nerf.model.rays.pixel_rays` makes them).
        world_from_cam: (..., 4, 4) the cameras' poses (broadcast against the rays;
            a single (4, 4) pose serves every ray); only the rotation is used.
        lens_xy: (..., 2) points in the unit disk (:func:`lens_offsets`), broadcast
            against the rays, e.g. rays (N, 1, 3) and lens points (1, S, 2) give (N, S, 3).
        focus_distance, aperture_radius: scalars (floats, or traced values under jit,
            so one compilation serves every focus and aperture), in the rays' units
            (:class:`ThinLens`).

    Returns:
        origins, directions: (..., 3) the lens rays; each passes through its pinhole
        ray's focus point ``o + D d`` at t = D, and its direction keeps camera-space z = -1
        (the offset lies in the lens plane), so t is still the camera depth.
    """
    xp = array_namespace(directions)
    rot = xp.asarray(world_from_cam)[..., :3, :3]
    lens_xy = xp.asarray(lens_xy, dtype=directions.dtype)
    ndim = max(origins.ndim, directions.ndim, lens_xy.ndim, rot.ndim - 1)

    def lift(x: Any) -> Any:
        # Leading axes made explicit: broadcasting by rank (numpy's) is refused under strict jax.
        return xp.reshape(x, (1,) * (ndim - x.ndim) + tuple(x.shape))

    # Columns 0 and 1 of the rotation are the camera's right and up axes in world coordinates.
    right, up = lift(rot[..., :, 0]), lift(rot[..., :, 1])
    lens_xy = lift(lens_xy)
    shift = aperture_radius * (lens_xy[..., 0:1] * right + lens_xy[..., 1:2] * up)
    new_origins = lift(origins) + shift
    # (o + D d - (o + shift)) / D: through the focus point, and no z change in camera space.
    new_directions = lift(directions) - shift / focus_distance
    return new_origins, new_directions
