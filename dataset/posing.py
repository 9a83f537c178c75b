"""The pose stage of ingest: import or solve poses, normalise the scene, choose its parameterisation.

Inputs are the dataset's frame names (file stems) and, for SfM, one 8-bit image per
frame (a camera JPEG or a proxy developed from the raw). Output: per-frame OpenGL
``world_from_cam`` in the normalised scene, near/far bounds, shared intrinsics
rescaled to the *binned* resolution, the rig kind and the scene space the field
will use:

- forward-facing -> ``ndc`` with near = 1 (the normalisation puts every near bound
  beyond it);
- 360 -> ``contract`` (the content the cameras look at inside the unit sphere, the
  background contracted; ``inner`` is the depth where linear sampling ends).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..poses.cameras import Intrinsics
from ..rawio import RawnerfError
from .manifest import Frame, SceneDescription

if TYPE_CHECKING:
    from ..poses.cameras import CameraPoses, KnownFocal
    from .discover import Capture
    from .ingest import IngestConfig


@dataclasses.dataclass(frozen=True)
class PosedFrames:
    world_from_cam: dict[str, np.ndarray]  # name -> (4, 4) OpenGL, normalised scene
    near_far: dict[str, tuple[float, float]]
    intrinsics: Intrinsics  # pinhole, at the binned resolution
    rig: str
    scene: SceneDescription
    source: str  # "sfm", "colmap", "llff" or "transforms"
    report: str
    dropped: tuple[tuple[str, str], ...]
    poses: CameraPoses

    def write_transforms(self, path: Path, frames: Sequence[Frame]) -> None:
        """nerfstudio's transforms.json of the posed frames, beside their images (see :mod:`.nerfstudio`).

        ``path`` sits in the dataset folder, which nerfstudio resolves ``file_path``
        and ``mask_path`` against; the images themselves are written by
        :func:`.nerfstudio.write_display_frames`.
        """
        from ..poses.formats import write_transforms_json
        from .nerfstudio import image_file, mask_file, nerfstudio_splits

        by_name = {f.name: f for f in frames}
        names = self.poses.names
        masked = [by_name[n].mask is not None for n in names]
        if any(masked) and not all(masked):
            raise ValueError("nerfstudio wants a mask for every frame or for none")
        write_transforms_json(
            path,
            self.poses,
            file_paths=[image_file(n) for n in names],
            mask_paths=[mask_file(n) for n in names] if all(masked) else None,
            splits=nerfstudio_splits([by_name[n] for n in names]),
        )


def _space(rig: str, poses: CameraPoses) -> SceneDescription:
    """The scene description of normalised ``poses`` (the normalisation is the caller's to add)."""
    if rig == "forward-facing":
        if poses.bounds is None:
            return SceneDescription("ndc", near=1.0, start=1.0, far=1e6)
        # Sample from a little before the nearest content to well beyond the farthest:
        # NDC puts its samples uniformly in disparity over that range.
        start = max(1.0, 0.9 * float(poses.bounds[:, 0].min()))
        far = 4.0 * float(poses.bounds[:, 1].max())
        return SceneDescription("ndc", near=1.0, start=start, far=far)
    near = 0.05
    if poses.bounds is not None:
        near = max(0.02, float(np.percentile(poses.bounds[:, 0], 5)) * 0.5)
    # Linear sampling reaches through the unit sphere from the farthest camera; disparity
    # sampling takes over beyond. Never less than 2, nerf's default for datasets without it
    # (a camera on the sphere), so cameras inside it keep the samples they had.
    inner = float(np.linalg.norm(poses.camera_centres, axis=1).max()) + 1.0
    return SceneDescription("contract", near=near, inner=max(inner, 2.0), far=1000.0)


def pose_frames(
    capture: Capture,
    names: Sequence[str],
    sfm_images: Mapping[str, Path],
    binned_shape: tuple[int, int],
    work_dir: Path,
    config: IngestConfig,
    progress: Callable[[str, int, int], None],
    *,
    proxies: bool,
    focal: KnownFocal | None = None,
) -> PosedFrames:
    """Poses the frames ``names`` (see the module docstring).

    ``proxies``: the SfM images are proxies made from the binned frames (integer
    block means, remainder cropped), not camera JPEGs of the whole frame; this
    decides how their intrinsics map to the binned resolution. ``focal``: the focal
    length the metadata states, held fixed by SfM (None: SfM finds it).
    """
    from ..poses.conventions import bounds_from_points, classify_rig, normalize_scene
    from ..poses.formats import match_by_stem, read_poses
    from ..poses.proxies import proxy_factor
    from ..poses.sfm import SfmConfig, solve_poses

    use_file = config.poses == "file" or (config.poses == "auto" and capture.pose_file is not None)
    dropped: list[tuple[str, str]] = []
    if use_file:
        assert capture.pose_file is not None and capture.pose_source is not None
        progress("poses", 0, 1)
        sorted_names = sorted(p.name for p in capture.images)
        raw_poses = read_poses(capture.pose_file if capture.pose_source != "colmap" else capture.root, sorted_names)
        poses, missing = match_by_stem(raw_poses, list(names))
        dropped += [(n, f"no pose for it in {capture.pose_file.name}") for n in missing]
        source = capture.pose_source
        report = f"poses imported from {capture.pose_file} ({len(poses)} of {len(names)} frames)"
        progress("poses", 1, 1)
    else:
        sfm = SfmConfig(min_registered_fraction=config.min_registered, num_threads=config.sfm_threads,
                        known_focal_factor=None if focal is None else focal.factor)  # fmt: skip
        progress("poses", 0, 1)
        result = solve_poses([(n, Path(sfm_images[n])) for n in names], work_dir, sfm)
        progress("poses", 1, 1)
        poses = result.poses
        dropped += list(result.dropped.items())
        source = "sfm"
        h, w = binned_shape
        if focal is not None:
            held = f"{focal.describe(w, h)} at the binned size"
        else:
            held = "focal length solved by SfM (the metadata has no focal-plane resolution or 35 mm equivalent)"
        report = result.report() + "\n" + held
    if len(poses) == 0:
        raise RawnerfError(capture.root, "no frame could be posed")
    h, w = binned_shape
    k0 = poses.intrinsics[0]
    # Intrinsics are in pixels of the images the poses were solved on. Proxies are f x f
    # block means of the binned frame (the remainder cropped): scale by f exactly. JPEGs
    # and pose files describe the whole frame: rescale it to the binned size.
    if source == "sfm" and proxies:
        f = proxy_factor(h, w, config.proxy_max_side)
        poses = poses.scaled(f, f, w, h)
    elif (k0.width, k0.height) != (w, h):
        poses = poses.rescaled(w, h)
    if poses.bounds is None and poses.points is not None and len(poses.points):
        poses = dataclasses.replace(poses, bounds=bounds_from_points(poses.world_from_cam, poses.points))
    rig = classify_rig(poses.world_from_cam)
    poses = normalize_scene(poses, rig)
    k = poses.intrinsics[0]
    intrinsics = Intrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=w, height=h)
    if not k.is_pinhole:
        report += "\nnote: the lens distortion of the solved camera is ignored by training (pinhole rays)"
    world = {n: poses.world_from_cam[i] for i, n in enumerate(poses.names)}
    near_far = {} if poses.bounds is None else {n: (float(b[0]), float(b[1])) for n, b in zip(poses.names, poses.bounds)}
    scene = dataclasses.replace(_space(rig, poses), normalisation=poses.world_from_source)
    report += f"\nrig: {rig} -> {scene.parameterisation} parameterisation"
    return PosedFrames(
        world_from_cam=world,
        near_far=near_far,
        intrinsics=intrinsics,
        rig=rig,
        scene=scene,
        source=source,
        report=report,
        dropped=tuple(dropped),
        poses=poses,
    )
