"""Rays from posed pinhole cameras, and the scene parameterisations that sample them.

Conventions for the whole module (and the ``nerf`` package):

- Cameras use **OpenGL** axes: x right, y up, the camera looks down -z.
  ``world_from_cam`` is (..., 4, 4) and maps camera coordinates to world ones.
- Intrinsics (:class:`rawnerf.poses.cameras.Intrinsics`, pinhole part only) are in
  pixels of the image the rays are for (the binned, half-resolution images of a
  dataset); pixel (u, v) has its centre at (u + 0.5, v + 0.5), v grows downwards.
- ``origins``, ``directions``: (..., 3) float32 world-space ray origins and
  directions (not normalised: the z component in camera space is -1, so a ray
  parameter ``t`` is the camera-space depth z).
- Parameterisations map world points into the unit cube [-1, 1]^3 where the field
  lives, and give each ray a sampling interval:

  * ``ndc`` (forward-facing captures, as in LLFF/NeRF): normalised device
    coordinates with the near plane at z = -near; the whole frustum out to
    infinity maps into the cube, sampled uniformly in NDC depth;
  * ``contract`` (360 captures): mip-NeRF 360's contraction, points inside the unit
    ball stay, outside ones are pulled to radius 2 (then halved into the cube),
    sampled uniformly in disparity beyond the unit ball;
  * ``box``: a bounded scene in [-1, 1]^3 sampled uniformly between near and far.

All functions are pure jax.numpy and run unchanged on CPU or GPU.
"""

from __future__ import annotations

from typing import Literal

import jax.numpy as jnp

from ...poses.cameras import Intrinsics

Parameterisation = Literal["ndc", "contract", "box"]
__all__ = ["Intrinsics", "Parameterisation", "contract", "pixel_rays", "rays_to_ndc"]


def pixel_rays(
    intrinsics: Intrinsics, world_from_cam: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """World-space rays through pixels (u, v).

    Args:
        intrinsics: the camera's intrinsics.
        world_from_cam: (R, 4, 4) float32, one pose per ray.
        u, v: (R,) float32 pixel column and row indices (centres at +0.5).

    Returns:
        origins, directions: (R, 3) float32; directions have camera-space z = -1.
    """
    x = (u + 0.5 - intrinsics.cx) / intrinsics.fx
    y = -(v + 0.5 - intrinsics.cy) / intrinsics.fy
    d_cam = jnp.stack([x, y, -jnp.ones_like(x)], axis=-1)
    rot = world_from_cam[..., :3, :3]
    directions = jnp.einsum("rij,rj->ri", rot, d_cam)
    origins = world_from_cam[..., :3, 3]
    return origins, directions


def rays_to_ndc(
    origins: jnp.ndarray, directions: jnp.ndarray, intrinsics: Intrinsics, near: float
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Moves rays to NDC space (forward-facing scenes; world -z is the viewing direction).

    The ray origin is first moved to the near plane z = -near, then projected; in
    NDC the ray is o' + t' d' with t' in [0, 1) covering near..infinity.

    Args:
        origins, directions: (R, 3) float32 world rays.
        intrinsics: for the focal lengths and image size of the projection.
        near: near plane distance (world units).

    Returns:
        origins, directions in NDC: (R, 3) float32.
    """
    t = -(near + origins[..., 2]) / directions[..., 2]
    o = origins + t[..., None] * directions
    ax = -2.0 * intrinsics.fx / intrinsics.width
    ay = -2.0 * intrinsics.fy / intrinsics.height
    oz = o[..., 2]
    o_ndc = jnp.stack([ax * o[..., 0] / oz, ay * o[..., 1] / oz, 1.0 + 2.0 * near / oz], axis=-1)
    d_ndc = jnp.stack(
        [
            ax * (directions[..., 0] / directions[..., 2] - o[..., 0] / oz),
            ay * (directions[..., 1] / directions[..., 2] - o[..., 1] / oz),
            -2.0 * near / oz,
        ],
        axis=-1,
    )
    return o_ndc, d_ndc


def contract(x: jnp.ndarray) -> jnp.ndarray:
    """mip-NeRF 360 contraction scaled into [-1, 1]^3: (..., 3) -> (..., 3).

    |x| <= 1 maps to x / 2; beyond, (2 - 1/|x|) x/|x| / 2, so infinity reaches radius 1.
    """
    norm_sq = jnp.maximum(jnp.sum(x * x, axis=-1, keepdims=True), 1e-10)
    norm = jnp.sqrt(norm_sq)
    outside = (2.0 - 1.0 / norm) * x / norm
    return 0.5 * jnp.where(norm <= 1.0, x, outside)
