"""The names of the files a synthetic capture holds, defined once for the writer and every reader.

:func:`~rawnerf.synth.capture.make_capture` writes, and evaluation, benchmarks and
tests read, a capture directory laid out as the :mod:`~rawnerf.synth.capture`
docstring describes (what each file holds is documented there)::

    capture.json                      the capture's manifest
    raw/NAME.dng, jpg/NAME.jpg        the train frames and their previews
    ground_truth/cameras.json         intrinsics and true poses
    ground_truth/miscalibration.json  true per-frame exposure factors
    ground_truth/SPLIT/NAME_KIND.EXT  per view: SPLIT "train" (the raw frames) or
                                      "test" (held-out views), KIND one of
                                      :data:`TRUTH_KINDS`
    transforms.json                   the true poses (only after write_true_poses)
    masks/NAME.png                    object masks (only after write_object_masks)

Readers ask :func:`capture_files` for a path instead of spelling it: a train
frame's clean raw is ``capture_files(root).view("IMG_0003").camera_rgb_clipped``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal

TruthKind = Literal["camera_rgb", "camera_rgb_clipped", "rec709", "depth_z", "depth_ray", "object_ids", "transient_mask"]
#: Every per-view ground-truth image, in the order the capture writes them.
TRUTH_KINDS: tuple[TruthKind, ...] = (
    "camera_rgb", "camera_rgb_clipped", "rec709", "depth_z", "depth_ray", "object_ids", "transient_mask",
)  # fmt: skip
#: The 8-bit images; the other kinds are float32 OpenEXR.
_PNG_KINDS = ("object_ids", "transient_mask")

TruthSplit = Literal["train", "test"]


@dataclasses.dataclass(frozen=True)
class ViewTruth:
    """The ground-truth files of one view: ``folder/NAME_KIND.exr`` (or ``.png``)."""

    folder: Path  # CAPTURE/ground_truth/train or CAPTURE/ground_truth/test
    name: str  # a train frame (IMG_0003) or a held-out view (TEST_0000)

    def file(self, kind: TruthKind) -> Path:
        return self.folder / f"{self.name}_{kind}{'.png' if kind in _PNG_KINDS else '.exr'}"

    @property
    def camera_rgb(self) -> Path:
        """(H/2, W/2, 3) float32 clean binned camera RGB, not clipped."""
        return self.file("camera_rgb")

    @property
    def camera_rgb_clipped(self) -> Path:
        """The same, each site clipped at white before binning (the scoring reference)."""
        return self.file("camera_rgb_clipped")

    @property
    def rec709(self) -> Path:
        return self.file("rec709")

    @property
    def depth_z(self) -> Path:
        """(H/2, W/2, 1) float32 z depth along -z, metres."""
        return self.file("depth_z")

    @property
    def depth_ray(self) -> Path:
        return self.file("depth_ray")

    @property
    def object_ids(self) -> Path:
        return self.file("object_ids")

    @property
    def transient_mask(self) -> Path:
        """8-bit, 255 where the frame's transient is seen; only for frames that have one."""
        return self.file("transient_mask")


@dataclasses.dataclass(frozen=True)
class CaptureFiles:
    """Where a capture directory ``root`` keeps each of its files (see the module docstring)."""

    root: Path

    @property
    def manifest(self) -> Path:
        return self.root / "capture.json"

    @property
    def raw_folder(self) -> Path:
        return self.root / "raw"

    @property
    def jpeg_folder(self) -> Path:
        return self.root / "jpg"

    @property
    def true_poses(self) -> Path:
        """Where :func:`~rawnerf.synth.capture.write_true_poses` puts them (a pose file ingest finds)."""
        return self.root / "transforms.json"

    @property
    def masks_folder(self) -> Path:
        """Where :func:`~rawnerf.synth.capture.write_object_masks` writes by default."""
        return self.root / "masks"

    @property
    def ground_truth(self) -> Path:
        return self.root / "ground_truth"

    @property
    def cameras(self) -> Path:
        return self.ground_truth / "cameras.json"

    @property
    def miscalibration(self) -> Path:
        return self.ground_truth / "miscalibration.json"

    def raw(self, name: str) -> Path:
        return self.raw_folder / f"{name}.dng"

    def jpeg(self, name: str) -> Path:
        return self.jpeg_folder / f"{name}.jpg"

    def truth_folder(self, split: TruthSplit) -> Path:
        return self.ground_truth / split

    def view(self, name: str, split: TruthSplit = "train") -> ViewTruth:
        """The ground truth of view ``name``: a train frame ("train") or a held-out view ("test")."""
        return ViewTruth(self.truth_folder(split), name)

    def relative(self, path: Path) -> str:
        """``path`` relative to the capture, with ``/`` (as ``capture.json`` and the pose files name files)."""
        return path.relative_to(self.root).as_posix()


def capture_files(capture_dir: str | os.PathLike[str]) -> CaptureFiles:
    """The file names of the capture directory ``capture_dir`` (which need not exist yet)."""
    return CaptureFiles(Path(capture_dir))
