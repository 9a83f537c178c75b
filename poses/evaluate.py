"""Pose accuracy against ground truth, after a similarity alignment.

SfM recovers a scene only up to a similarity (its own origin, orientation and
scale), so an estimate is first aligned to the truth, then compared per image.
The alignment's rotation is the robust mean of the per-image rotation offsets
(``R_true @ R_est.T``, an iteratively reweighted chordal mean, close to their
geodesic median); its scale and translation are then the least-squares fit of the
camera centres. Fitting the rotation to the centres alone (Umeyama) is ill-posed
for a forward-facing rig, whose centres lie nearly in a plane: noise across that
plane tilts the whole estimate and shows up as the same error in every image.
:func:`~rawnerf.poses.conventions.fit_similarity` is the centres-only fit.

- rotation error: the angle (degrees) between the true and the aligned
  camera-to-world rotations;
- centre error: the distance between the true and the aligned camera centres, as a
  fraction of the *rig size*, the largest distance between two true camera centres
  (stricter than the scene depth for forward-facing captures, whose cameras span a
  small part of the scene).

Images are matched by name; images missing from the estimate are counted, not
compared.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .cameras import CameraPoses, Similarity
from .conventions import rotation_angle_deg

_REWEIGHTING_STEPS = 20


@dataclasses.dataclass(frozen=True, eq=False)
class PoseErrors:
    """Per-image errors of an estimate, and the alignment used.

    ``names`` are the images compared; ``rotation_deg`` and ``centre_error`` are
    (K,) float64 in that order; ``missing`` lists truth images the estimate lacks.
    """

    names: tuple[str, ...]
    rotation_deg: np.ndarray
    centre_error: np.ndarray
    rig_size: float
    truth_from_estimate: Similarity
    missing: tuple[str, ...]

    def summary(self) -> dict[str, float]:
        """Median and max of both errors, as plain floats (for tables and JSON)."""
        return {
            "rotation_median_deg": float(np.median(self.rotation_deg)),
            "rotation_max_deg": float(self.rotation_deg.max()),
            "centre_median_frac": float(np.median(self.centre_error)),
            "centre_max_frac": float(self.centre_error.max()),
        }


def mean_rotation(rotations: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations -> (3, 3) robust mean (reweighted chordal mean, near the geodesic median).

    Weights 1 / angle to the current mean: one badly posed image barely moves it.
    """
    weights = np.ones(len(rotations))
    mean = np.eye(3)
    for _ in range(_REWEIGHTING_STEPS):
        u, _, vt = np.linalg.svd(np.einsum("k,kij->ij", weights, rotations))
        mean = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
        angles = np.deg2rad(rotation_angle_deg(np.broadcast_to(mean, rotations.shape), rotations))
        weights = 1.0 / np.maximum(angles, 1e-9)
    return mean


def align_to_truth(estimate: np.ndarray, truth: np.ndarray) -> Similarity:
    """The similarity taking (K, 4, 4) estimated camera-to-world poses onto the true ones (module docstring)."""
    rotation = mean_rotation(truth[:, :3, :3] @ np.swapaxes(estimate[:, :3, :3], 1, 2))
    source = estimate[:, :3, 3] @ rotation.T
    target = truth[:, :3, 3]
    ds = source - source.mean(axis=0)
    dt = target - target.mean(axis=0)
    scale = float((ds * dt).sum() / max(float((ds**2).sum()), 1e-300))
    return Similarity(scale, rotation, target.mean(axis=0) - scale * source.mean(axis=0))


def compare_poses(estimate: CameraPoses, truth: CameraPoses) -> PoseErrors:
    """Aligns ``estimate`` to ``truth`` (module docstring) and measures each image's error.

    Needs at least 3 images in common.
    """
    common = [n for n in truth.names if n in set(estimate.names)]
    missing = tuple(n for n in truth.names if n not in set(estimate.names))
    if len(common) < 3:
        raise ValueError(f"only {len(common)} images in common; need 3 to align")
    est = estimate.subset(common)
    ref = truth.subset(common)
    truth_from_estimate = align_to_truth(est.world_from_cam, ref.world_from_cam)
    aligned = truth_from_estimate.apply_to_poses(est.world_from_cam)
    rotation = rotation_angle_deg(aligned[:, :3, :3], ref.world_from_cam[:, :3, :3])
    centres = truth.camera_centres
    rig_size = float(np.linalg.norm(centres[:, None] - centres[None], axis=-1).max())
    distance = np.linalg.norm(aligned[:, :3, 3] - ref.camera_centres, axis=1)
    return PoseErrors(
        names=tuple(common),
        rotation_deg=rotation,
        centre_error=distance / max(rig_size, 1e-12),
        rig_size=rig_size,
        truth_from_estimate=truth_from_estimate,
        missing=missing,
    )
