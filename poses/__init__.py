"""Camera poses: SfM with pycolmap, pose file formats, conventions and scene normalisation.

- :mod:`.cameras`: the records (:class:`CameraPoses`, :class:`Intrinsics`,
  :class:`Similarity`) and the conventions every pose follows (OpenGL
  camera-to-world, ``a_from_b`` naming, pixel coordinates).
- :mod:`.conventions`: axis changes (OpenCV, OpenGL, LLFF), near/far bounds from
  sparse points, forward-facing vs 360 detection, scene normalisation, similarity
  fitting.
- :mod:`.proxies`: bright, denoised 8-bit SfM images developed from linear raw
  data, so that dark frames still pose.
- :mod:`.sfm`: :func:`solve_poses`, pycolmap SIFT + matching + mapping with
  dropped-image reporting and a checked model choice.
- :mod:`.formats`: COLMAP models, LLFF ``poses_bounds.npy`` and nerfstudio
  ``transforms.json`` in and out.
- :mod:`.evaluate`: pose errors against ground truth after similarity alignment.
- :mod:`.lens`: a thin lens in front of the pinhole (synthetic defocus): its
  sample pattern and rays, for the field's renderer and the synthetic truth alike.
"""

from .cameras import FULL_FRAME_DIAGONAL_MM, CameraPoses, Intrinsics, KnownFocal, Similarity, focal_from_metadata
from .conventions import (
    RigKind,
    bounds_from_points,
    classify_rig,
    content_radius,
    depths_from_points,
    fit_similarity,
    focus_point,
    invert_rigid,
    llff_to_opengl,
    normalization_for,
    normalize_scene,
    opencv_to_opengl,
    opengl_to_llff,
    opengl_to_opencv,
    rotation_angle_deg,
)
from .evaluate import PoseErrors, align_to_truth, compare_poses
from .formats import (
    find_colmap_model,
    intrinsics_from_colmap_camera,
    match_by_stem,
    poses_from_reconstruction,
    read_colmap_model,
    read_poses,
    read_poses_bounds,
    read_transforms_json,
    write_poses_bounds,
    write_transforms_json,
)
from .proxies import (
    gray_world_gains,
    proxy_factor,
    proxy_from_linear,
    proxy_from_raw,
    white_balance_gains,
    write_proxy,
)
from .sfm import SfmConfig, SfmResult, solve_poses

__all__ = [
    "FULL_FRAME_DIAGONAL_MM",
    "CameraPoses",
    "Intrinsics",
    "KnownFocal",
    "PoseErrors",
    "RigKind",
    "SfmConfig",
    "SfmResult",
    "Similarity",
    "align_to_truth",
    "bounds_from_points",
    "classify_rig",
    "compare_poses",
    "content_radius",
    "depths_from_points",
    "find_colmap_model",
    "fit_similarity",
    "focal_from_metadata",
    "focus_point",
    "gray_world_gains",
    "intrinsics_from_colmap_camera",
    "invert_rigid",
    "llff_to_opengl",
    "match_by_stem",
    "normalization_for",
    "normalize_scene",
    "opencv_to_opengl",
    "opengl_to_llff",
    "opengl_to_opencv",
    "poses_from_reconstruction",
    "proxy_factor",
    "proxy_from_linear",
    "proxy_from_raw",
    "read_colmap_model",
    "read_poses",
    "read_poses_bounds",
    "read_transforms_json",
    "rotation_angle_deg",
    "solve_poses",
    "white_balance_gains",
    "write_poses_bounds",
    "write_proxy",
    "write_transforms_json",
]
