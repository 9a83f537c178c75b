"""Pinhole cameras, ray generation and analytic ray-primitive intersection.

Conventions for the whole :mod:`rawnerf.synth` package:

- World units are metres; the world frame is right-handed with +y up.
- Cameras follow the OpenGL convention: a camera looks down its own -z axis,
  +x points right and +y up in the image. ``world_from_cam`` is the (4, 4)
  float64 camera-to-world pose; its last column is the camera centre.
- Image coordinates: pixel (row v, column u) covers [u, u + 1] x [v, v + 1] and its
  centre is (u + 0.5, v + 0.5); ``fx, fy, cx, cy`` are in pixels in these
  coordinates, so a centred principal point is (W / 2, H / 2) and binning 2x2
  halves all four exactly (see :func:`binned_camera`).
- The ray through image point (x, y) has the camera-space direction
  ((x - cx) / fx, -(y - cy) / fy, -1): not normalised, with unit depth, so the
  ray parameter t of a hit *is* its z depth and the ray distance is t * |d|.
- Ray batches are component-major: origins and directions are (3, N) float32
  arrays (rows x, y, z), because every step is elementwise per component and
  contiguous rows are what numpy is fastest on. A shared origin is (3, 1).
- Intersections return, per ray, the nearest t > ``t_min`` (np.inf on a miss).
  Surfaces are two-sided: normals returned by :func:`surface_at` face the ray.
- Surface coordinates ``uv`` are (2, N) float32 metres along the surface, used by
  textures; every primitive defines its own chart (see :func:`surface_at`).

Primitives are frozen records of float64 parameters (host-side geometry); the
per-ray arithmetic is float32.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

_F32 = np.float32


@dataclasses.dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A pinhole camera: intrinsics in pixels and the OpenGL camera-to-world pose."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    world_from_cam: np.ndarray  # (4, 4) float64

    @property
    def centre(self) -> np.ndarray:
        """(3,) float64 camera centre in world coordinates."""
        return self.world_from_cam[:3, 3]

    def intrinsics(self) -> dict[str, float | int]:
        """The intrinsics as a JSON-ready dict (pixels, pixel-centre at +0.5)."""
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}


def camera_from_fov(width: int, height: int, hfov_deg: float, world_from_cam: np.ndarray) -> PinholeCamera:
    """A camera with square pixels, centred principal point and horizontal field of view ``hfov_deg``."""
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
    return PinholeCamera(
        float(f),
        float(f),
        width / 2.0,
        height / 2.0,
        int(width),
        int(height),
        np.asarray(world_from_cam, dtype=np.float64),
    )


def binned_camera(camera: PinholeCamera) -> PinholeCamera:
    """The camera of a 2x2-binned image: half the size, all intrinsics halved, same pose.

    Binned pixel (i, j) covers mosaic pixels 2i..2i+1, 2j..2j+1, so its centre
    (j + 0.5, i + 0.5) is the mosaic point (2j + 1, 2i + 1): the scaling is exact.
    """
    return dataclasses.replace(
        camera,
        fx=camera.fx / 2.0,
        fy=camera.fy / 2.0,
        cx=camera.cx / 2.0,
        cy=camera.cy / 2.0,
        width=camera.width // 2,
        height=camera.height // 2,
    )


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """(4, 4) float64 OpenGL camera-to-world pose at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError(f"look_at: view direction {forward} is parallel to up {up}")
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, -forward, eye
    return pose


def camera_rays(camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Rays through every pixel centre, row-major (v, then u).

    Returns:
        origins: (3, 1) float32 world camera centre.
        directions: (3, H * W) float32 world directions with unit camera depth
            (the z-depth of a hit at parameter t is t).
    """
    u = (np.arange(camera.width, dtype=np.float64) + 0.5 - camera.cx) / camera.fx
    v = -(np.arange(camera.height, dtype=np.float64) + 0.5 - camera.cy) / camera.fy
    rot = camera.world_from_cam[:3, :3]
    # d_world = R (u, v, -1): an outer sum per component, no (N, 3) temporaries.
    dirs = np.empty((3, camera.height, camera.width), dtype=_F32)
    for k in range(3):
        dirs[k] = (rot[k, 0] * u[None, :] + rot[k, 1] * v[:, None] - rot[k, 2]).astype(_F32)
    origins = camera.centre.astype(_F32).reshape(3, 1)
    return origins, dirs.reshape(3, -1)


# --- primitives -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Sphere:
    """A sphere; its chart is (longitude, latitude) x radius metres about the local +y axis."""

    center: np.ndarray  # (3,) float64 m
    radius: float  # m


@dataclasses.dataclass(frozen=True, eq=False)
class Quad:
    """A rectangle (two-sided) spanned by orthonormal ``axis_u``, ``axis_v`` around ``center``.

    Half extents may be ``np.inf`` for an infinite plane. Its chart is
    (u + half_u, v + half_v) metres, so a finite quad maps to [0, 2 half_u] x [0, 2 half_v]
    (an infinite extent is charted from the centre instead).
    """

    center: np.ndarray  # (3,) float64 m
    axis_u: np.ndarray  # (3,) float64 unit
    axis_v: np.ndarray  # (3,) float64 unit, orthogonal to axis_u
    half_u: float  # m
    half_v: float  # m

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.axis_u, self.axis_v)


@dataclasses.dataclass(frozen=True, eq=False)
class Box:
    """An oriented box: ``rotation`` (3, 3) maps box-local axes to world, ``half_size`` (3,) m.

    A ray starting inside sees the inside walls (so a box can be a room). Its chart
    puts each face at its own offset so the six faces do not repeat one patch.
    """

    center: np.ndarray  # (3,) float64 m
    half_size: np.ndarray  # (3,) float64 m
    rotation: np.ndarray  # (3, 3) float64, world_from_local


Primitive = Sphere | Quad | Box


def make_sphere(center: Sequence[float], radius: float) -> Sphere:
    return Sphere(np.asarray(center, dtype=np.float64), float(radius))


def make_quad(
    center: Sequence[float], axis_u: Sequence[float], axis_v: Sequence[float], half_u: float, half_v: float
) -> Quad:
    """A quad; the axes are normalised and checked orthogonal."""
    u = np.asarray(axis_u, dtype=np.float64)
    v = np.asarray(axis_v, dtype=np.float64)
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    if abs(float(u @ v)) > 1e-6:
        raise ValueError(f"quad axes {u} and {v} are not orthogonal")
    return Quad(np.asarray(center, dtype=np.float64), u, v, float(half_u), float(half_v))


def rotation_y(degrees: float) -> np.ndarray:
    """(3, 3) float64 rotation about +y (counter-clockwise seen from above)."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def make_box(center: Sequence[float], size: Sequence[float], yaw_deg: float = 0.0) -> Box:
    """A box of full ``size`` (3,) m, turned by ``yaw_deg`` about +y."""
    return Box(np.asarray(center, dtype=np.float64), np.asarray(size, dtype=np.float64) / 2.0, rotation_y(yaw_deg))


# --- intersection -----------------------------------------------------------------------------


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _column(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=_F32).reshape(3, 1)


def intersect(primitive: Primitive, origins: np.ndarray, directions: np.ndarray, t_min: float) -> np.ndarray:
    """(N,) float32 nearest ray parameter t > ``t_min`` of each ray with ``primitive``; inf on a miss.

    Args:
        origins: (3, N) or (3, 1) float32 world points, m.
        directions: (3, N) float32 world directions (any length; t is in their units).
    """
    match primitive:
        case Sphere():
            return _intersect_sphere(primitive, origins, directions, t_min)
        case Quad():
            return _intersect_quad(primitive, origins, directions, t_min)
        case Box():
            return _intersect_box(primitive, origins, directions, t_min)
    raise TypeError(f"not a primitive: {type(primitive).__name__}")


def _nearest_root(t0: np.ndarray, t1: np.ndarray, hit: np.ndarray, t_min: float) -> np.ndarray:
    """t0 <= t1 per ray: the first one past t_min, inf where none or no hit."""
    t = np.where(t0 > t_min, t0, t1)
    return np.where(hit & (t > t_min), t, _F32(np.inf)).astype(_F32, copy=False)


def _intersect_sphere(s: Sphere, o: np.ndarray, d: np.ndarray, t_min: float) -> np.ndarray:
    oc = o - _column(s.center)
    a = _dot3(d, d)
    b = _dot3(oc, d)
    c = _dot3(oc, oc) - _F32(s.radius * s.radius)
    disc = b * b - a * c
    hit = disc >= 0
    root = np.sqrt(np.maximum(disc, _F32(0)))
    inv_a = _F32(1) / a
    return _nearest_root((-b - root) * inv_a, (-b + root) * inv_a, hit, t_min)


def _intersect_quad(q: Quad, o: np.ndarray, d: np.ndarray, t_min: float) -> np.ndarray:
    n = _column(q.normal)
    denom = _dot3(d, n)
    oc = _column(q.center) - o
    # A ray parallel to the plane gives t = +-inf or nan; those compare False below.
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _dot3(oc, n) / denom
        p = o + t * d - _column(q.center)
        inside = (np.abs(_dot3(p, _column(q.axis_u))) <= q.half_u) & (np.abs(_dot3(p, _column(q.axis_v))) <= q.half_v)
    hit = inside & (t > t_min) & np.isfinite(t)
    return np.where(hit, t, _F32(np.inf)).astype(_F32, copy=False)


def _to_local(b: Box, v: np.ndarray) -> np.ndarray:
    """(3, N) world vectors -> box-local (R^T v)."""
    r = b.rotation.astype(_F32)
    return np.stack([r[0, k] * v[0] + r[1, k] * v[1] + r[2, k] * v[2] for k in range(3)])


def _intersect_box(b: Box, o: np.ndarray, d: np.ndarray, t_min: float) -> np.ndarray:
    n = d.shape[1]
    # Slab tests only for rays that meet the bounding sphere: most rays miss a small box.
    bound = Sphere(b.center, float(np.linalg.norm(b.half_size)))
    cand = np.flatnonzero(_intersect_sphere(bound, o, d, t_min) < np.inf)
    out = np.full(n, np.inf, dtype=_F32)
    if cand.size == 0:
        return out
    d = d[:, cand]
    o = o if o.shape[1] == 1 else o[:, cand]
    lo = _to_local(b, o - _column(b.center))
    ld = _to_local(b, d)
    t_near = np.full(cand.size, -np.inf, dtype=_F32)
    t_far = np.full(cand.size, np.inf, dtype=_F32)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            inv = _F32(1) / ld[k]
            h = _F32(b.half_size[k])
            t1 = (-h - lo[k]) * inv
            t2 = (h - lo[k]) * inv
            # fmin/fmax skip the NaN of 0/0 (a ray in a slab's plane).
            t_near = np.fmax(t_near, np.fmin(t1, t2))
            t_far = np.fmin(t_far, np.fmax(t1, t2))
    out[cand] = _nearest_root(t_near, t_far, t_near <= t_far, t_min)
    return out


def cast_nearest(
    primitives: Sequence[Primitive], origins: np.ndarray, directions: np.ndarray, t_min: float = 1e-4
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray among ``primitives``.

    Returns:
        t: (N,) float32 ray parameter of the nearest hit, inf on a miss.
        index: (N,) int32 index into ``primitives``, -1 on a miss.
    """
    n = directions.shape[1]
    best = np.full(n, np.inf, dtype=_F32)
    index = np.full(n, -1, dtype=np.int32)
    for k, prim in enumerate(primitives):
        t = intersect(prim, origins, directions, t_min)
        closer = t < best
        best = np.where(closer, t, best)
        index[closer] = k
    return best, index


def occluded(
    primitives: Sequence[Primitive], origins: np.ndarray, directions: np.ndarray, t_max: float, t_min: float = 1e-4
) -> np.ndarray:
    """(N,) bool: True where some primitive is hit with ``t_min`` < t < ``t_max`` (shadow rays)."""
    blocked = np.zeros(directions.shape[1], dtype=bool)
    for prim in primitives:
        blocked |= intersect(prim, origins, directions, t_min) < t_max
    return blocked


def surface_at(primitive: Primitive, points: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals facing the rays and surface coordinates at hit points on ``primitive``.

    Args:
        points: (3, N) float32 world hit points on the primitive, m.
        directions: (3, N) float32 directions of the rays that hit them.

    Returns:
        normals: (3, N) float32 unit normals with dot(normal, direction) <= 0.
        uv: (2, N) float32 surface coordinates, m (the primitive's chart).
    """
    match primitive:
        case Sphere():
            rel = (points - _column(primitive.center)) * _F32(1.0 / primitive.radius)
            normals = rel
            lon = np.arctan2(rel[0], rel[2])
            lat = np.arcsin(np.clip(rel[1], -1, 1))
            uv = np.stack([lon, lat]) * _F32(primitive.radius)
        case Quad():
            normals = np.broadcast_to(_column(primitive.normal), points.shape).copy()
            rel = points - _column(primitive.center)
            # Finite quads start their chart at a corner; infinite planes at the centre.
            offset_u = primitive.half_u if np.isfinite(primitive.half_u) else 0.0
            offset_v = primitive.half_v if np.isfinite(primitive.half_v) else 0.0
            uv = np.stack(
                [
                    _dot3(rel, _column(primitive.axis_u)) + _F32(offset_u),
                    _dot3(rel, _column(primitive.axis_v)) + _F32(offset_v),
                ]
            )
        case Box():
            local = _to_local(primitive, points - _column(primitive.center))
            scaled = np.abs(local) / primitive.half_size.astype(_F32)[:, None]
            axis = np.argmax(scaled, axis=0)
            sign = np.where(np.take_along_axis(local, axis[None], axis=0)[0] >= 0, _F32(1), _F32(-1))
            local_n = np.zeros_like(local)
            np.put_along_axis(local_n, axis[None], sign[None], axis=0)
            r = primitive.rotation.astype(_F32)
            normals = np.stack([r[k, 0] * local_n[0] + r[k, 1] * local_n[1] + r[k, 2] * local_n[2] for k in range(3)])
            # Each face: the two other local axes, shifted by a per-face offset.
            u_axis = np.array([2, 0, 0])[axis]
            v_axis = np.array([1, 2, 1])[axis]
            face = axis * 2 + (sign > 0)
            offset = face.astype(_F32) * _F32(0.37)
            uv = np.stack(
                [
                    np.take_along_axis(local, u_axis[None], axis=0)[0] + offset,
                    np.take_along_axis(local, v_axis[None], axis=0)[0] + _F32(0.61) * offset,
                ]
            )
        case _:
            raise TypeError(f"not a primitive: {type(primitive).__name__}")
    normals = normals.astype(_F32, copy=False)
    flip = _dot3(normals, directions) > 0
    normals = np.where(flip[None], -normals, normals)
    return normals, uv.astype(_F32, copy=False)
