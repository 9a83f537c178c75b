"""Camera rigs: where the views of a synthetic capture stand and look.

Two rigs, each a frozen record of its geometry, turned into (4, 4) float64 OpenGL
camera-to-world poses (see :mod:`rawnerf.synth.geometry` for the convention):

- :class:`ForwardFacingRig`: cameras on a small disc in a plane facing the scene,
  all looking at one target point, like a hand-held LLFF capture. Train views sit
  on a jittered sunflower (Fibonacci) spiral over the disc, so any count covers it
  evenly; held-out test views sit on a second spiral rotated between them.
- :class:`OrbitRig`: cameras on a circle around the scene centre, looking at it,
  over the full 360 degrees, with a gentle height wave; test views sit halfway
  between train views.

Train poses of view i depend only on (rig, count, i, jitter rng); jitter comes
from the generator passed in.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .geometry import look_at

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


@dataclasses.dataclass(frozen=True)
class ForwardFacingRig:
    """Cameras on a disc of ``radius_m`` around ``centre`` in the plane normal to the view axis."""

    centre: tuple[float, float, float]  # m, world
    target: tuple[float, float, float]  # m, the point every view looks at
    radius_m: float  # disc radius
    jitter_m: float = 0.0  # random offset of each position, m
    hfov_deg: float = 60.0


@dataclasses.dataclass(frozen=True)
class OrbitRig:
    """Cameras on a circle of ``radius_m`` about the vertical axis through ``centre``."""

    centre: tuple[float, float, float]  # m, the point every view looks at
    radius_m: float
    height_m: float  # camera height above the centre
    height_wave_m: float = 0.0  # amplitude of a two-cycle height variation
    hfov_deg: float = 50.0


Rig = ForwardFacingRig | OrbitRig


def _disc_basis(rig: ForwardFacingRig) -> tuple[np.ndarray, np.ndarray]:
    axis = np.asarray(rig.target, dtype=np.float64) - np.asarray(rig.centre, dtype=np.float64)
    axis /= np.linalg.norm(axis)
    right = np.cross(axis, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, axis)
    return right, up


def _spiral_poses(rig: ForwardFacingRig, count: int, phase: float, rng: np.random.Generator | None) -> list[np.ndarray]:
    right, up = _disc_basis(rig)
    centre = np.asarray(rig.centre, dtype=np.float64)
    poses = []
    for i in range(count):
        r = rig.radius_m * np.sqrt((i + 0.5) / count)
        a = i * _GOLDEN_ANGLE + phase
        eye = centre + r * (np.cos(a) * right + np.sin(a) * up)
        if rng is not None and rig.jitter_m > 0:
            eye = eye + rng.uniform(-rig.jitter_m, rig.jitter_m, 3)
        poses.append(look_at(eye, rig.target))
    return poses


def forward_facing_poses(rig: ForwardFacingRig, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``count`` jittered train poses on the rig's disc, (4, 4) float64 each."""
    return _spiral_poses(rig, count, 0.0, rng)


def forward_facing_held_out_poses(rig: ForwardFacingRig, count: int) -> list[np.ndarray]:
    """``count`` held-out poses on the disc, on a spiral turned half a golden angle from the train one."""
    return _spiral_poses(rig, count, 0.5 * _GOLDEN_ANGLE + 1.0, None)


def _orbit_pose(rig: OrbitRig, angle: float) -> np.ndarray:
    centre = np.asarray(rig.centre, dtype=np.float64)
    height = rig.height_m + rig.height_wave_m * np.sin(2.0 * angle)
    eye = centre + np.array([rig.radius_m * np.sin(angle), height, rig.radius_m * np.cos(angle)])
    return look_at(eye, centre)


def orbit_poses(rig: OrbitRig, count: int) -> list[np.ndarray]:
    """``count`` poses evenly spaced over 360 degrees (view i at 360 i / count degrees)."""
    return [_orbit_pose(rig, 2.0 * np.pi * i / count) for i in range(count)]


def orbit_held_out_poses(rig: OrbitRig, count: int, train_count: int) -> list[np.ndarray]:
    """``count`` held-out poses spread over 360 degrees, each halfway between two train views."""
    step = 2.0 * np.pi / train_count
    picks = np.floor(np.arange(count) * train_count / max(count, 1)).astype(int)
    return [_orbit_pose(rig, step * (k + 0.5)) for k in picks]


def train_poses(rig: Rig, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The train poses of either rig."""
    match rig:
        case ForwardFacingRig():
            return forward_facing_poses(rig, count, rng)
        case OrbitRig():
            return orbit_poses(rig, count)
    raise TypeError(f"not a rig: {type(rig).__name__}")


def held_out_poses(rig: Rig, count: int, train_count: int) -> list[np.ndarray]:
    """The held-out test poses of either rig (none coincides with a train pose)."""
    match rig:
        case ForwardFacingRig():
            return forward_facing_held_out_poses(rig, count)
        case OrbitRig():
            return orbit_held_out_poses(rig, count, train_count)
    raise TypeError(f"not a rig: {type(rig).__name__}")
