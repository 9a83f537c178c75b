"""Ray casting a :class:`~rawnerf.synth.scenes.Scene`: radiance, depth and object masks.

- :func:`render_radiance`: (H, W, 3) float32 linear Rec.709 scene radiance, one
  ray through each pixel centre (point sampling; textures are pre-filtered by
  their mip pyramids, so distant surfaces do not alias).
- :func:`render_sensor_radiance`: the light a sensor site collects, as a camera
  forms it: the radiance averaged over each site's square footprint (an ``s x s``
  grid of rays per site, a 100 % fill factor) and blurred by a Gaussian lens
  PSF of ``sigma`` sites (an anti-aliasing filter, aberrations and diffraction
  together). Point sampling makes every edge a step one site wide, sharper than
  any camera records, and a bright lamp's edge then costs any smooth
  reconstruction far more than it would on a real capture.
- a thin lens (:class:`rawnerf.poses.lens.ThinLens`, metres) in front of
  the pinhole: :func:`render_sensor_radiance` with ``lens`` averages the rays
  through the lens's points (:func:`rawnerf.poses.lens.lens_offsets`, the
  pattern the field's renderer uses) in linear radiance: the depth-of-field truth
  a defocused render of a trained run is scored against.
- :func:`render_geometry`: per pixel z depth and ray distance (m) and the id of
  the visible object, for the same rays.

Depth: a ray's direction has unit camera depth (see :mod:`rawnerf.synth.geometry`),
so the hit parameter t is the z depth and the ray distance is t * |d|. Pixels
whose ray hits nothing (never in the closed named scenes) get depth 0 and id 0.

Everything is vectorised over all rays of an image at once, float32.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..poses.lens import ThinLens, lens_offsets, thin_lens_rays
from .geometry import PinholeCamera, camera_rays, cast_nearest, occluded, surface_at
from .scenes import Scene
from .textures import sample_texture

_F32 = np.float32
#: Shadow rays start this far (m) off the surface, against self-intersection.
_SHADOW_OFFSET = 1e-3
#: Grazing views read at most this much coarser texture than face-on ones.
_MIN_COS = 0.05


@dataclasses.dataclass(frozen=True, eq=False)
class GeometryImages:
    """What the rays of one camera hit, per pixel."""

    z: np.ndarray  # (H, W) float32 m, depth along the camera's -z axis; 0 where nothing is hit
    distance: np.ndarray  # (H, W) float32 m, from the camera centre to the hit; 0 where nothing is hit
    object_id: np.ndarray  # (H, W) uint8, SceneObject.object_id of the hit, 0 where nothing


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def shade_rays(scene: Scene, origins: np.ndarray, directions: np.ndarray, pixel_angle: float) -> np.ndarray:
    """Radiance arriving along each ray.

    Args:
        origins: (3, 1) or (3, N) float32 world ray origins, m.
        directions: (3, N) float32 world directions.
        pixel_angle: angle (rad) one pixel spans, to size texture footprints.

    Returns:
        (3, N) float32 linear Rec.709 radiance (0 where nothing is hit).
    """
    n = directions.shape[1]
    t, index = cast_nearest([o.primitive for o in scene.objects], origins, directions)
    dir_len = np.sqrt(_dot3(directions, directions))
    radiance = np.zeros((3, n), dtype=_F32)
    albedo = np.zeros((3, n), dtype=_F32)
    points = np.zeros((3, n), dtype=_F32)
    normals = np.zeros((3, n), dtype=_F32)
    for k, obj in enumerate(scene.objects):
        sel = np.flatnonzero(index == k)
        if sel.size == 0:
            continue
        d = directions[:, sel]
        o = origins if origins.shape[1] == 1 else origins[:, sel]
        p = o + t[sel] * d
        nrm, uv = surface_at(obj.primitive, p, d)
        cos = np.abs(_dot3(nrm, d)) / dir_len[sel]
        footprint = t[sel] * dir_len[sel] * _F32(pixel_angle) / np.maximum(cos, _F32(_MIN_COS))
        mat = obj.material
        if mat.albedo is not None:
            albedo[:, sel] = sample_texture(mat.albedo, uv, footprint)
        if np.any(mat.emission > 0):
            emitted = mat.emission[:, None]
            if mat.emission_pattern is not None:
                emitted = emitted * sample_texture(mat.emission_pattern, uv, footprint)
            radiance[:, sel] += emitted
        points[:, sel] = p
        normals[:, sel] = nrm
    lit = np.flatnonzero(np.any(albedo > 0, axis=0))
    if lit.size:
        radiance[:, lit] += albedo[:, lit] * _irradiance(scene, points[:, lit], normals[:, lit])
    return radiance


def _irradiance(scene: Scene, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(3, M) float32: ambient + direct light per unit albedo at surface points (already / pi)."""
    total = np.broadcast_to(scene.ambient.astype(_F32)[:, None], points.shape).copy()
    casters = [o.primitive for o in scene.objects if o.casts_shadow]
    start = points + _F32(_SHADOW_OFFSET) * normals
    for light in scene.lights:
        to_light = light.position.astype(_F32)[:, None] - points
        dist2 = _dot3(to_light, to_light)
        inv_dist = _F32(1) / np.sqrt(dist2)
        weight = np.maximum(_dot3(normals, to_light) * inv_dist, _F32(0)) / (_F32(np.pi) * dist2)
        if light.facing is not None:
            weight *= np.maximum(-_dot3(to_light, light.facing.astype(_F32)[:, None]) * inv_dist, _F32(0))
        active = np.flatnonzero(weight > 0)
        if light.casts_shadows and casters and active.size:
            # Shadow rays are cast from the light (one shared origin is cheaper) to the
            # lifted surface points, which they reach at t = 1.
            origin = light.position.astype(_F32).reshape(3, 1)
            blocked = occluded(casters, origin, start[:, active] - origin, t_max=1.0 - 1e-4)
            weight[active[blocked]] = 0
        total += light.intensity.astype(_F32)[:, None] * weight
    return total


def render_radiance(scene: Scene, camera: PinholeCamera) -> np.ndarray:
    """(H, W, 3) float32 linear Rec.709 radiance through each pixel centre of ``camera`` (point sampling)."""
    return render_sensor_radiance(scene, camera)


def render_sensor_radiance(
    scene: Scene, camera: PinholeCamera, site_samples: int = 1, psf_sigma: float = 0.0, lens: ThinLens | None = None
) -> np.ndarray:
    """(H, W, 3) float32 linear Rec.709 radiance each site of ``camera`` integrates.

    Args:
        site_samples: s, the rays per site side: s x s rays on a regular grid
            over the site's footprint, averaged (1 = the centre ray, point sampling).
        psf_sigma: standard deviation (sites) of the Gaussian lens PSF applied to
            the integrated image; 0 = none. The image is rendered with a margin of
            ceil(3 sigma) sites so light from just outside the frame blurs in, as
            it does on a sensor.
        lens: a thin lens (metres) in front of the pinhole: every site ray is
            traced through the lens's ``samples`` points, all aimed at the ray's
            point on the focus plane, and averaged; None (or radius 0) is the pinhole.
    """
    from scipy.ndimage import gaussian_filter

    if site_samples < 1 or not psf_sigma >= 0:
        raise ValueError(f"site_samples must be >= 1 and psf_sigma >= 0, got {site_samples}, {psf_sigma}")
    m = int(np.ceil(3.0 * psf_sigma)) if psf_sigma > 0 else 0
    total = np.zeros((3, (camera.height + 2 * m) * (camera.width + 2 * m)), dtype=np.float64)
    s = int(site_samples)
    for j in range(s):
        for i in range(s):
            # Shifting the principal point moves every ray by the same sub-site offset.
            du, dv = (i + 0.5) / s - 0.5, (j + 0.5) / s - 0.5
            sub = dataclasses.replace(
                camera, cx=camera.cx + m - du, cy=camera.cy + m - dv, width=camera.width + 2 * m, height=camera.height + 2 * m
            )
            origins, directions = camera_rays(sub)
            # Each ray stands for 1/s of a site, so textures are read that much finer.
            total += _through_lens(scene, camera, origins, directions, 1.0 / (camera.fx * s), lens)
    image = (total / (s * s)).T.reshape(camera.height + 2 * m, camera.width + 2 * m, 3)
    if m:
        image = gaussian_filter(image, sigma=(psf_sigma, psf_sigma, 0.0), mode="nearest", truncate=3.0)
        image = image[m:-m, m:-m]
    return np.ascontiguousarray(image, dtype=_F32)


def _through_lens(scene: Scene, camera: PinholeCamera, origins: np.ndarray, directions: np.ndarray,
                  pixel_angle: float, lens: ThinLens | None) -> np.ndarray:  # fmt: skip
    """(3, N) float64 radiance of pinhole rays ((3, 1) origin, (3, N) directions), or their mean over a lens."""
    if lens is None or lens.aperture_radius == 0:
        return shade_rays(scene, origins, directions, pixel_angle).astype(np.float64)
    total = np.zeros(directions.shape, np.float64)
    for xy in lens_offsets(lens.samples):
        # One lens point shifts every ray's origin alike: the origin stays shared, (3, 1).
        o, d = thin_lens_rays(origins.T, directions.T, camera.world_from_cam, xy, lens.focus_distance, lens.aperture_radius)
        total += shade_rays(scene, o.T.astype(_F32), np.ascontiguousarray(d.T, dtype=_F32), pixel_angle)
    return total / lens.samples


def render_geometry(scene: Scene, camera: PinholeCamera) -> GeometryImages:
    """Depth, ray distance and object ids through each pixel centre of ``camera``."""
    origins, directions = camera_rays(camera)
    t, index = cast_nearest([o.primitive for o in scene.objects], origins, directions)
    hit = index >= 0
    z = np.where(hit, t, _F32(0))
    distance = z * np.sqrt(_dot3(directions, directions))
    ids = np.array([0] + [o.object_id for o in scene.objects], dtype=np.uint8)[index + 1]
    shape = (camera.height, camera.width)
    return GeometryImages(z.reshape(shape).astype(_F32), distance.reshape(shape).astype(_F32), ids.reshape(shape))
