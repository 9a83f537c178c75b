"""Record types for posed cameras, and the conventions every pose in rawnerf follows.

Naming: ``a_from_b`` is the transform that maps coordinates in frame ``b`` to frame
``a``. So ``world_from_cam`` (camera-to-world) takes a point in camera coordinates
to world coordinates, and ``cam_from_world`` (COLMAP's world-to-camera) is its
inverse. Transforms compose right to left: ``a_from_c = a_from_b @ b_from_c``.

Camera axes:

- **OpenGL** (rawnerf, nerfstudio, NeRF): x right, y up, the camera looks down -z.
  Every ``world_from_cam`` stored in a :class:`CameraPoses` uses these axes.
- **OpenCV** (COLMAP): x right, y down, the camera looks down +z.
- **LLFF** (``poses_bounds.npy``): the rotation's columns are (down, right,
  backwards).

Only the camera axes differ between them; the world frame is whatever the source
(SfM or a pose file) used, followed by the normalisation recorded in
``CameraPoses.world_from_source``.

Pixel coordinates (intrinsics): origin at the top-left *corner* of the top-left
pixel, x to the right, y down, in pixels of the image the poses were solved on
(COLMAP's and nerfstudio's convention). The centre of pixel (row i, column j) is
(j + 0.5, i + 0.5), and a centred principal point is (width / 2, height / 2).
With this convention a resize by a factor is an exact scaling of fx, fy, cx, cy,
which is what :meth:`Intrinsics.rescaled` does (e.g. to the half-resolution 2x2
binned raw images).

Shapes and dtypes: poses are (N, 4, 4) float64 rigid transforms (last row
0 0 0 1), points (P, 3) float64 world coordinates, bounds (N, 2) float64 near/far
depths along each camera's optical axis, in world units. Poses are geometry, not
pixels: float64 is kept on purpose (they are few and small).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


#: The diagonal (mm) of a 36 x 24 mm frame, which a 35 mm equivalent focal length refers to.
FULL_FRAME_DIAGONAL_MM = 43.2666


@dataclasses.dataclass(frozen=True)
class KnownFocal:
    """A focal length the capture's metadata states: ``factor`` x the longer image side, and
    which tags said it."""

    factor: float
    source: str

    def describe(self, width: int, height: int) -> str:
        return f"focal length held at {self.factor * max(width, height):.1f} px ({self.source})"


def focal_from_metadata(metadata: Sequence[Mapping[str, Any]], width: int, height: int) -> KnownFocal | None:
    """The focal length the frames' metadata states, for their ``width`` x ``height`` mosaics.

    ``width``, ``height``: the active area in sensor pixels (what FocalPlaneXResolution
    counts); the factor holds for any image of the whole frame (binned, JPEG, proxy).
    ``metadata``: each frame's :class:`rawnerf.rawio.Metadata` as JSON. Exact from
    the lens focal length (mm) and the sensor's pixels per mm (FocalPlaneXResolution),
    else from the 35 mm equivalent (a whole number of mm, so within about 2 %) and
    the frame's diagonal. None unless every frame states it and they agree within
    0.5 % (a zoom that moved between frames has no one focal length), or when the
    value is implausible. The shared Sony ARW (129 mm, shot in APS-C crop mode, 35 mm
    equivalent 193) gives 5.36 x its 5184-pixel width, within 1 % of what its
    23.8 mm-wide crop makes of 129 mm.
    """
    values: list[tuple[float, str]] = []
    for m in metadata:
        mm, per_mm, f35 = m.get("focal_length_mm"), m.get("focal_plane_px_per_mm"), m.get("focal_length_35mm")
        if mm and per_mm:
            values.append((mm * per_mm, "FocalLength x FocalPlaneXResolution"))
        elif f35:
            values.append((f35 / FULL_FRAME_DIAGONAL_MM * float(np.hypot(width, height)), "FocalLengthIn35mmFilm"))
        else:
            return None
    if not values or len({src for _, src in values}) > 1:
        return None
    f = np.array([v for v, _ in values])
    if f.max() > 1.005 * f.min():
        return None
    factor = float(np.median(f)) / max(width, height)
    # Outside 0.2 to 20 (a field of view past 136 degrees, or under 3) the tags are not believed.
    return KnownFocal(factor, values[0][1]) if 0.2 <= factor <= 20.0 else None


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera with optional OpenCV-style distortion, in pixels.

    ``k1, k2`` are radial and ``p1, p2`` tangential coefficients of OpenCV's model
    (nerfstudio's "OPENCV"); all zero means an ideal pinhole.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def is_pinhole(self) -> bool:
        return self.k1 == 0.0 and self.k2 == 0.0 and self.p1 == 0.0 and self.p2 == 0.0

    def matrix(self) -> np.ndarray:
        """The (3, 3) float64 calibration matrix K (pixels from normalised camera coordinates)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rescaled(self, width: int, height: int) -> Intrinsics:
        """The same camera for the whole frame resized to ``width`` x ``height`` pixels.

        Exact for a resize of the whole frame; distortion coefficients act on
        normalised coordinates and do not change.
        """
        return self.scaled(width / self.width, height / self.height, width, height)

    def scaled(self, sx: float, sy: float, width: int, height: int) -> Intrinsics:
        """The same camera on a pixel grid ``sx`` (``sy``) times finer, ``width`` x ``height`` pixels.

        For grids that share the top-left corner, e.g. a proxy image made by
        averaging ``f`` x ``f`` blocks of the binned image (cropping the remainder):
        ``proxy_intrinsics.scaled(f, f, binned_width, binned_height)`` is the binned
        image's camera even though ``f * proxy_width`` may fall short of its width.
        """
        return dataclasses.replace(
            self, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy,
            width=int(width), height=int(height),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Similarity:
    """``x_new = scale * rotation @ x_old + translation``: a rigid motion and a uniform scale.

    Fields: ``scale`` float, ``rotation`` (3, 3) float64 orthonormal with
    determinant +1, ``translation`` (3,) float64 in the new frame's units.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, dtype=np.float64).reshape(3))

    @staticmethod
    def identity() -> Similarity:
        return Similarity(1.0, np.eye(3), np.zeros(3))

    def matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    def apply_to_points(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) float64 points in the old frame -> (..., 3) float64 in the new one."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def apply_to_poses(self, world_from_cam: np.ndarray) -> np.ndarray:
        """(N, 4, 4) camera-to-old-world -> (N, 4, 4) camera-to-new-world (still rigid).

        Camera centres move like points; orientations rotate; the scale changes only
        distances, so the camera's own axes stay unit length.
        """
        out = np.array(world_from_cam, dtype=np.float64)
        out[..., :3, :3] = self.rotation @ out[..., :3, :3]
        out[..., :3, 3] = self.apply_to_points(out[..., :3, 3])
        return out

    def inverse(self) -> Similarity:
        rotation = self.rotation.T
        return Similarity(1.0 / self.scale, rotation, -(rotation @ self.translation) / self.scale)

    def after(self, first: Similarity) -> Similarity:
        """The similarity that applies ``first``, then ``self``."""
        return Similarity(
            self.scale * first.scale,
            self.rotation @ first.rotation,
            self.scale * (self.rotation @ first.translation) + self.translation,
        )


@dataclasses.dataclass(frozen=True, eq=False)
class CameraPoses:
    """Posed cameras: names, OpenGL camera-to-world poses, intrinsics, optional points and bounds.

    Fields:
        names: one name per image (as the source names it: a COLMAP image name, a
            transforms.json ``file_path``, or the dataset's image name).
        world_from_cam: (N, 4, 4) float64 camera-to-world, OpenGL camera axes.
        intrinsics: N :class:`Intrinsics`, one per image (a shared camera is the
            same object repeated), in pixels of the images the poses were solved on.
        points: (P, 3) float64 sparse world points, or None.
        bounds: (N, 2) float64 near/far depth per image in world units, or None.
        world_from_source: the similarity already applied to the source's world
            frame (identity for raw SfM output); ``world_from_source.inverse()``
            undoes it.
    """

    names: tuple[str, ...]
    world_from_cam: np.ndarray
    intrinsics: tuple[Intrinsics, ...]
    points: np.ndarray | None = None
    bounds: np.ndarray | None = None
    world_from_source: Similarity = dataclasses.field(default_factory=Similarity.identity)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        poses = np.asarray(self.world_from_cam, dtype=np.float64)
        intrinsics = tuple(self.intrinsics)
        n = len(names)
        if poses.shape != (n, 4, 4):
            raise ValueError(f"world_from_cam must be ({n}, 4, 4) for {n} names, got {poses.shape}")
        if len(intrinsics) != n:
            raise ValueError(f"need {n} intrinsics, got {len(intrinsics)}")
        if len(set(names)) != n:
            raise ValueError("image names must be unique")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "world_from_cam", poses)
        object.__setattr__(self, "intrinsics", intrinsics)
        if self.points is not None:
            object.__setattr__(self, "points", np.asarray(self.points, dtype=np.float64).reshape(-1, 3))
        if self.bounds is not None:
            bounds = np.asarray(self.bounds, dtype=np.float64)
            if bounds.shape != (n, 2):
                raise ValueError(f"bounds must be ({n}, 2), got {bounds.shape}")
            object.__setattr__(self, "bounds", bounds)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def camera_centres(self) -> np.ndarray:
        """(N, 3) float64 camera centres in world coordinates."""
        return self.world_from_cam[:, :3, 3]

    @property
    def viewing_directions(self) -> np.ndarray:
        """(N, 3) float64 unit optical axes in world coordinates (OpenGL -z)."""
        return -self.world_from_cam[:, :3, 2]

    @property
    def shared_intrinsics(self) -> Intrinsics | None:
        """The one camera all images share, or None when they differ."""
        first = self.intrinsics[0] if self.intrinsics else None
        return first if all(k == first for k in self.intrinsics) else None

    def rescaled(self, width: int, height: int) -> CameraPoses:
        """The same poses with every camera's intrinsics resized to ``width`` x ``height``."""
        return dataclasses.replace(self, intrinsics=tuple(k.rescaled(width, height) for k in self.intrinsics))

    def scaled(self, sx: float, sy: float, width: int, height: int) -> CameraPoses:
        """The same poses with every camera on a finer pixel grid (:meth:`Intrinsics.scaled`)."""
        return dataclasses.replace(self, intrinsics=tuple(k.scaled(sx, sy, width, height) for k in self.intrinsics))

    def transformed(self, new_from_world: Similarity) -> CameraPoses:
        """Moves the whole scene (poses, points, bounds) by a similarity and records it."""
        return CameraPoses(
            names=self.names,
            world_from_cam=new_from_world.apply_to_poses(self.world_from_cam),
            intrinsics=self.intrinsics,
            points=None if self.points is None else new_from_world.apply_to_points(self.points),
            bounds=None if self.bounds is None else self.bounds * new_from_world.scale,
            world_from_source=new_from_world.after(self.world_from_source),
        )

    def subset(self, names: Sequence[str]) -> CameraPoses:
        """The poses of ``names``, in that order (KeyError names the first one missing)."""
        index = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise KeyError(missing[0])
        rows = [index[n] for n in names]
        return CameraPoses(
            names=tuple(names),
            world_from_cam=self.world_from_cam[rows],
            intrinsics=tuple(self.intrinsics[r] for r in rows),
            points=self.points,
            bounds=None if self.bounds is None else self.bounds[rows],
            world_from_source=self.world_from_source,
        )
