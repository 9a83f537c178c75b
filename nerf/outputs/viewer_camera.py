"""The viewer's cameras: viser's camera state to and from our poses, and the pinhole it renders.

viser (``client.camera``) gives an orientation ``wxyz`` (w, x, y, z quaternion of
R_world_camera) and a ``position`` in **OpenCV** camera axes (x right, y down, looks
down +z), a vertical field of view ``fov`` (radians) and the canvas aspect. Our
``world_from_cam`` (:mod:`rawnerf.nerf.model.rays`) uses **OpenGL** axes (x right, y
up, looks down -z): the two rotations differ by diag(1, -1, -1) on the camera side,
``R_gl = R_cv @ diag(1, -1, -1)``; the centre is the same point.

Poses are (4, 4) float64 rigid transforms; quaternions (4,) float64 (w, x, y, z).
"""

from __future__ import annotations

import math

import numpy as np

from ...poses.cameras import Intrinsics

#: Camera-side flip between OpenCV and OpenGL axes (its own inverse).
GL_FROM_CV = np.diag([1.0, -1.0, -1.0])


def matrix_from_wxyz(wxyz: np.ndarray) -> np.ndarray:
    """(3, 3) float64 rotation of a (4,) (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(wxyz, np.float64) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def wxyz_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """(4,) float64 (w, x, y, z) unit quaternion of a (3, 3) rotation, w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(rotation, np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def world_from_viser(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    """(4, 4) float64 OpenGL world_from_cam of a viser camera (``wxyz``, ``position`` (3,))."""
    m = np.eye(4)
    m[:3, :3] = matrix_from_wxyz(wxyz) @ GL_FROM_CV
    m[:3, 3] = np.asarray(position, np.float64)
    return m


def viser_from_world(world_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz (4,), position (3,)) of the viser camera at an OpenGL (4, 4) world_from_cam."""
    m = np.asarray(world_from_cam, np.float64)
    return wxyz_from_matrix(m[:3, :3] @ GL_FROM_CV), m[:3, 3].copy()


def look_of(world_from_cam: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, look_at, up_direction), each (3,) float64, that put viser's orbit
    camera at ``world_from_cam`` (OpenGL), looking at a point ``distance`` ahead."""
    m = np.asarray(world_from_cam, np.float64)
    position = m[:3, 3].copy()
    return position, position - distance * m[:3, 2], m[:3, 1].copy()


def vertical_fov(intr: Intrinsics) -> float:
    """Vertical field of view (radians) of a pinhole."""
    return 2.0 * math.atan(0.5 * intr.height / intr.fy)


def viewer_intrinsics(fov_y: float, aspect: float, height: int) -> Intrinsics:
    """A centred pinhole with square pixels: ``height`` rows, ``round(height * aspect)``
    columns (at least 1), vertical field of view ``fov_y`` radians."""
    height = max(1, int(height))
    width = max(1, int(round(height * aspect)))
    f = 0.5 * height / math.tan(0.5 * fov_y)
    return Intrinsics(fx=f, fy=f, cx=0.5 * width, cy=0.5 * height, width=width, height=height)
