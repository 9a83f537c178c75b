"""Pose conventions and scene geometry: axis changes, bounds, rig type, normalisation, alignment.

Conventions (see :mod:`rawnerf.poses.cameras`): poses are (N, 4, 4) float64
``world_from_cam`` (camera-to-world) rigid transforms; OpenGL camera axes (x right,
y up, looking down -z) unless a name says otherwise. Depth is distance along the
optical axis, positive in front of the camera.

- Axis changes: :func:`opencv_to_opengl` / :func:`opengl_to_opencv` flip the
  camera's y and z axes (the same operation both ways); :func:`llff_to_opengl` /
  :func:`opengl_to_llff` reorder LLFF's (down, right, backwards) columns.
- :func:`bounds_from_points`: per-image near/far depth from the sparse points each
  image sees, as low/high percentiles of their positive depths (LLFF's
  ``poses_bounds.npy`` uses the 0.1 and 99.9 percentiles).
- :func:`classify_rig`: "forward-facing" when every optical axis is within
  ``max_angle_deg`` of their mean direction, else "360".
- :func:`normalize_scene`: centres, rotates and scales a scene; the similarity is
  recorded in the result so it can be undone (rules in its docstring);
  :func:`content_radius` sizes a 360 scene by what its cameras look at.
- :func:`fit_similarity`: least-squares similarity between corresponding point
  sets (Umeyama's closed form), used to compare poses with ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from .cameras import CameraPoses, Similarity

RigKind = Literal["forward-facing", "360"]

#: Flips camera y and z: OpenCV (y down, +z forward) <-> OpenGL (y up, -z forward).
_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])
#: LLFF near-bound margin: the nearest near bound is scaled to 1 / 0.75 so the NDC
#: near plane at depth 1 stays in front of all content (LLFF's own choice).
FORWARD_FACING_NEAR_MARGIN = 0.75


def invert_rigid(a_from_b: np.ndarray) -> np.ndarray:
    """(..., 4, 4) float64 rigid transforms -> their inverses ``b_from_a`` (exact, no solve)."""
    a_from_b = np.asarray(a_from_b, dtype=np.float64)
    rotation = np.swapaxes(a_from_b[..., :3, :3], -1, -2)
    out = np.zeros_like(a_from_b)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rotation, a_from_b[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def opencv_to_opengl(world_from_cam_opencv: np.ndarray) -> np.ndarray:
    """(..., 4, 4) camera-to-world with OpenCV camera axes -> the same cameras in OpenGL axes."""
    return np.asarray(world_from_cam_opencv, dtype=np.float64) @ _FLIP_YZ


def opengl_to_opencv(world_from_cam_opengl: np.ndarray) -> np.ndarray:
    """(..., 4, 4) camera-to-world with OpenGL camera axes -> OpenCV axes (the inverse flip)."""
    return np.asarray(world_from_cam_opengl, dtype=np.float64) @ _FLIP_YZ


def llff_to_opengl(world_from_cam_llff: np.ndarray) -> np.ndarray:
    """(..., 3, 4) LLFF camera-to-world, columns (down, right, backwards, centre) -> (..., 4, 4) OpenGL.

    OpenGL's right is LLFF's second column, up is minus its first, backwards its third.
    """
    m = np.asarray(world_from_cam_llff, dtype=np.float64)
    out = np.zeros(m.shape[:-2] + (4, 4))
    out[..., :3, 0] = m[..., :3, 1]
    out[..., :3, 1] = -m[..., :3, 0]
    out[..., :3, 2] = m[..., :3, 2]
    out[..., :3, 3] = m[..., :3, 3]
    out[..., 3, 3] = 1.0
    return out


def opengl_to_llff(world_from_cam_opengl: np.ndarray) -> np.ndarray:
    """(..., 4, 4) OpenGL camera-to-world -> (..., 3, 4) LLFF columns (down, right, backwards, centre)."""
    m = np.asarray(world_from_cam_opengl, dtype=np.float64)
    out = np.empty(m.shape[:-2] + (3, 4))
    out[..., 0] = -m[..., :3, 1]
    out[..., 1] = m[..., :3, 0]
    out[..., 2] = m[..., :3, 2]
    out[..., 3] = m[..., :3, 3]
    return out


def depths_from_points(world_from_cam: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 4, 4) OpenGL poses, (P, 3) world points -> (N, P) float64 depth along each optical axis."""
    centres = world_from_cam[:, :3, 3]
    forward = -world_from_cam[:, :3, 2]
    # (p - c) . f = p . f - c . f: no (N, P, 3) temporary.
    return forward @ np.asarray(points, dtype=np.float64).T - np.einsum("nk,nk->n", centres, forward)[:, None]


def bounds_from_points(
    world_from_cam: np.ndarray,
    points: np.ndarray,
    visible: Sequence[np.ndarray] | None = None,
    percentiles: tuple[float, float] = (0.1, 99.9),
) -> np.ndarray:
    """Per-image near/far depth bounds from sparse points, like LLFF's ``poses_bounds.npy``.

    Args:
        world_from_cam: (N, 4, 4) float64 OpenGL camera-to-world.
        points: (P, 3) float64 world points.
        visible: per image, an integer index array into ``points`` of the points it
            observes; None means every point counts for every image.
        percentiles: low and high percentile (0..100) of the positive depths.

    Returns:
        (N, 2) float64 near/far in world units. Only points in front of the camera
        count. An image that sees no point in front of it gets the bounds of all
        points in front of it, or else the median bounds of the other images.
    """
    world_from_cam = np.asarray(world_from_cam, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = world_from_cam.shape[0]
    if points.shape[0] == 0:
        raise ValueError("no sparse points to take bounds from")
    bounds = np.full((n, 2), np.nan)
    # One image at a time: an (N, P) depth table of a large model would not fit in memory.
    for i in range(n):
        pose = world_from_cam[i : i + 1]
        seen = points if visible is None else points[np.asarray(visible[i], dtype=np.int64)]
        depths = depths_from_points(pose, seen)[0]
        front = depths[depths > 0]
        if front.size == 0 and visible is not None:
            depths = depths_from_points(pose, points)[0]
            front = depths[depths > 0]
        if front.size:
            bounds[i] = np.percentile(front, percentiles)
    missing = np.isnan(bounds[:, 0])
    if missing.all():
        raise ValueError("no sparse point lies in front of any camera")
    if missing.any():
        bounds[missing] = np.median(bounds[~missing], axis=0)
    return bounds


def classify_rig(world_from_cam: np.ndarray, max_angle_deg: float = 60.0) -> RigKind:
    """"forward-facing" if every optical axis is within ``max_angle_deg`` of their mean, else "360".

    ``world_from_cam`` is (N, 4, 4) float64 OpenGL. A hand-held LLFF-style capture
    spreads its axes by 10-30 degrees; an orbit, even a half one, spreads them by
    90 degrees or more, and a full orbit's mean direction nearly vanishes.
    """
    directions = -np.asarray(world_from_cam, dtype=np.float64)[:, :3, 2]
    mean = directions.mean(axis=0)
    norm = np.linalg.norm(mean)
    if norm < 1e-6:
        return "360"
    cosines = directions @ (mean / norm)
    return "forward-facing" if cosines.min() >= np.cos(np.deg2rad(max_angle_deg)) else "360"


def focus_point(world_from_cam: np.ndarray) -> np.ndarray | None:
    """(3,) float64 point nearest to all optical axes (least squares), or None if they are parallel."""
    centres = world_from_cam[:, :3, 3]
    directions = -world_from_cam[:, :3, 2]
    projectors = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    a = projectors.sum(axis=0)
    b = np.einsum("nij,nj->i", projectors, centres)
    # Parallel axes leave a rank-2 system: their "intersection" is at infinity.
    if np.linalg.cond(a) > 1e6:
        return None
    return np.linalg.solve(a, b)


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:
        # Opposite vectors: half a turn about any axis orthogonal to a.
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


#: The unit sphere of a 360 scene is this much larger than the content radius its bounds give.
CONTENT_MARGIN = 1.1
#: ... and at least this share of the farthest camera's distance (a bound cut short by
#: a stray near point would otherwise shrink the scene to a speck).
MIN_CONTENT_SHARE = 0.25


def content_radius(poses: CameraPoses, centre: np.ndarray) -> float:
    """Radius (world units) about ``centre`` of the content a 360 capture looks at.

    Each camera's nearest content (its near bound, a depth along its axis) lies at
    least ``distance - near`` from the centre towards it. The radius is the 90th
    percentile of that over the cameras, times :data:`CONTENT_MARGIN`: in most views
    the nearest content is off the axis (a plinth's corner, the floor at the frame's
    foot), so most views under-reach, and a stray point in a tenth of them does not
    move it. It is capped at the farthest camera's distance (cameras among the
    content, as in a room shot outwards, all stay inside the unit sphere) and kept
    above :data:`MIN_CONTENT_SHARE` of it. Without bounds it is that distance.
    """
    distances = np.linalg.norm(poses.camera_centres - centre, axis=1)
    farthest = float(distances.max())
    if poses.bounds is None:
        return farthest
    reach = distances - np.asarray(poses.bounds, dtype=np.float64)[:, 0]
    radius = CONTENT_MARGIN * float(np.percentile(reach, 90))
    return float(np.clip(radius, MIN_CONTENT_SHARE * farthest, farthest))


def normalization_for(poses: CameraPoses, rig: RigKind) -> Similarity:
    """The similarity :func:`normalize_scene` applies (new world from current world).

    - "forward-facing" (LLFF's recentring): the mean camera goes to the origin,
      the average orientation becomes the world axes (so the average camera looks
      down -z with y up), and the scene is scaled so the smallest near bound is
      1 / 0.75 (the NDC near plane at depth 1 stays in front of everything).
      Without bounds, the farthest camera is put at distance 1 instead.
    - "360": the point the optical axes converge on (least squares; the mean
      camera centre when the axes are parallel) goes to the origin, the mean
      camera up vector is rotated onto +y, and the scene is scaled so the unit
      sphere holds the content the cameras look at (:func:`content_radius`): the
      cameras of an orbit round an object then sit outside it, and the field's
      finest cells (which the contraction keeps for the unit sphere) go to the
      object instead of to the air between it and the cameras. Without bounds
      the farthest camera is put at distance 1 instead.
    """
    poses_m = poses.world_from_cam
    centres = poses.camera_centres
    if rig == "forward-facing":
        centre = centres.mean(axis=0)
        back = poses_m[:, :3, 2].mean(axis=0)
        back /= np.linalg.norm(back)
        up = poses_m[:, :3, 1].mean(axis=0)
        right = np.cross(up, back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        world_from_average = np.stack([right, up, back], axis=1)
        rotation = world_from_average.T
        if poses.bounds is not None:
            scale = 1.0 / (FORWARD_FACING_NEAR_MARGIN * float(poses.bounds[:, 0].min()))
        else:
            scale = 1.0 / max(float(np.linalg.norm(centres - centre, axis=1).max()), 1e-12)
    elif rig == "360":
        centre = focus_point(poses_m)
        if centre is None:
            centre = centres.mean(axis=0)
        up = poses_m[:, :3, 1].mean(axis=0)
        norm = np.linalg.norm(up)
        rotation = np.eye(3) if norm < 1e-6 else _rotation_taking(up / norm, np.array([0.0, 1.0, 0.0]))
        scale = 1.0 / max(content_radius(poses, centre), 1e-12)
    else:
        raise ValueError(f"unknown rig kind {rig!r}")
    return Similarity(scale, rotation, -scale * (rotation @ centre))


def normalize_scene(poses: CameraPoses, rig: RigKind) -> CameraPoses:
    """Centres, rotates and scales the scene by :func:`normalization_for`'s rules.

    The applied similarity is composed into ``world_from_source``;
    ``result.transformed(step.inverse())`` with ``step = normalization_for(...)``
    (or ``result.world_from_source.inverse()`` for the whole history) undoes it.
    """
    return poses.transformed(normalization_for(poses, rig))


def fit_similarity(source: np.ndarray, target: np.ndarray) -> Similarity:
    """Least-squares ``target ~ scale * R @ source + t`` (Umeyama 1991), as target_from_source.

    Args:
        source, target: (K, 3) float64 corresponding points, K >= 3 and not all on
            one line (else the rotation about that line is arbitrary).
    """
    source = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    target = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if source.shape != target.shape or source.shape[0] < 3:
        raise ValueError(f"need at least 3 corresponding points, got {source.shape} and {target.shape}")
    mu_s = source.mean(axis=0)
    mu_t = target.mean(axis=0)
    ds = source - mu_s
    dt = target - mu_t
    covariance = dt.T @ ds / source.shape[0]
    u, sigma, vt = np.linalg.svd(covariance)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0  # a reflection would fit better: take the best proper rotation instead
    rotation = u @ np.diag(d) @ vt
    variance = float((ds**2).sum()) / source.shape[0]
    scale = float(sigma @ d) / variance if variance > 0 else 1.0
    return Similarity(scale, rotation, mu_t - scale * rotation @ mu_s)


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations a, b -> (...,) float64 angle of the rotation between them, degrees."""
    relative = np.swapaxes(np.asarray(a, dtype=np.float64), -1, -2) @ np.asarray(b, dtype=np.float64)
    # ||R - I||_F = 2 sqrt(2) sin(angle / 2): unlike arccos of the trace, this keeps
    # its precision for the small angles that pose errors are.
    distance = np.linalg.norm(relative - np.eye(3), axis=(-2, -1))
    return np.rad2deg(2.0 * np.arcsin(np.clip(distance / (2.0 * np.sqrt(2.0)), 0.0, 1.0)))
