"""The on-disk dataset that ``rawnerf-ingest`` writes and ``rawnerf-train`` reads.

Layout of a dataset directory::

    manifest.json      versioned description (below); the only file a reader must parse
    images.npy         (N, H, W, 3) float16 binned linear camera RGB, 0 = black, 1 = white,
                       negatives kept (noise below black); memory-mapped on load
    saturated.npy      (N, H, W) bool, True where a site of the 2x2 tile reached white
    masks.npy          (N, H, W) float16 in [0, 1], the fraction of each pixel that is the
                       object; only when ingested with --masks (``masks_file`` in the manifest)
    transforms.json    the posed frames for nerfstudio (``ns-train nerfacto --data DATASET``):
                       poses, intrinsics, split lists, ``file_path`` = images/NAME.png
    images/NAME.png    (H, W, 3) uint8 sRGB of each posed frame, one develop for the scene
    masks/NAME.png     (H, W) uint8 nerfstudio mask of each posed frame (only with --masks)
    sfm/               SfM proxies, database and log (only when SfM was run)

``H, W`` are the *binned* (half-resolution) sizes; intrinsics in the manifest and in
transforms.json are for that resolution. The PNGs are for nerfstudio and people, not
read by rawnerf (:mod:`.nerfstudio` says how they are developed). Arrays are ``.npy`` (no pickles: loaded with
``allow_pickle=False``). float16 keeps about 3 significant digits, far finer than
the shot noise of any real pixel, and halves the size of float32.

``manifest.json`` (``version`` 1), read and written as the typed records of
:mod:`.manifest` (:class:`~.manifest.Manifest` and its parts, named after the keys).
Scene-wide keys:

- ``format`` ``"rawnerf-dataset"``, ``version`` 1, ``created_by`` (``"rawnerf X.Y.Z"``);
- ``capture``: the absolute path of the capture folder ingested; ``kind``: ``"raw"``
  or ``"exr"``;
- ``images_file``, ``saturated_file``: the arrays above (default ``images.npy``,
  ``saturated.npy``); ``image_shape``: binned ``[H, W]``;
- ``intrinsics``: pinhole ``fx, fy, cx, cy`` (pixels) and ``width, height`` of the
  binned images (lens distortion a pose source reports is not stored);
- ``rig``: ``"forward-facing"`` or ``"360"`` (readers of older datasets: ``"unknown"``);
- ``scene``: the space the field is trained in (:mod:`.posing`):
  ``parameterisation`` (``"ndc"`` or ``"contract"``), ``near`` and ``far`` depths, for
  ndc ``start`` (where sampling starts; older datasets: 0) and for contract
  ``inner`` (the depth where linear sampling ends; older datasets: the field's
  default), and ``normalisation``: the similarity from the pose source's world to
  the scene (``scale``, ``rotation`` 3x3, ``translation`` 3), scene units per source
  unit in ``scale``; all depths in scene units;
- ``pose_source`` (``"sfm"``, ``"colmap"``, ``"llff"`` or ``"transforms"``) and
  ``pose_report`` (what posing did, for people); ``holdout_every``: every Nth posed
  frame is in the test split (0: none);
- ``exposure``: ``groups`` (each ``shutter_s``, ``iso``, ``f_number``; the latter two
  null when unknown), ``reference_group`` (its index: relative exposures are
  against it, its calibration is fixed) and ``stops_spanned`` (log2 of the largest
  over the smallest relative exposure) (:mod:`.exposure`);
- ``dropped``: the inputs left out, each ``{"name", "reason"}``;
- ``images``: one entry per slot of the arrays (below);
- ``timings``: seconds per ingest stage (``discover_s``, ``decode_s``, ...).

Per image (``images``):

- ``name`` (the file stem), ``source`` (the file, relative to the capture), ``sha256``;
- ``split``: ``"train"``, ``"test"`` or ``"unposed"``;
- ``exposure_time_s``, ``iso``, ``f_number`` as the file states them (null if not);
  ``relative_exposure`` (against the reference group) and ``exposure_group``;
- ``cfa_pattern`` (e.g. ``"RGGB"``; ``""`` for EXR), ``black_level`` (2x2 DN per site
  of the tile; ``[]`` for EXR), ``white_level`` (DN; 0 for EXR);
- ``mean_signal`` (mean binned value, fraction of white), ``saturated_fraction``
  and ``problems`` (lint lines for people);
- ``develop``: the as-shot colour transform, null for EXR or without colour
  metadata: ``method``, ``white_balance``, ``wb_gains`` (3), ``white_xy`` (CIE xy or
  null), ``cct_k`` (kelvin or null), ``rec709_from_camera`` (3x3, white-balanced
  camera RGB -> linear Rec.709) and ``rec709_from_raw`` (3x3, binned camera RGB ->
  linear Rec.709, the white balance folded in: what renders of the scene need);
- ``metadata``: the file's metadata (:meth:`rawnerf.rawio.Metadata.to_json`; for an
  EXR only ``exposure_time_s``, ``iso``, ``f_number``, ``matrix_source``);
- if posed, ``world_from_cam`` (4x4 camera-to-world, OpenGL axes, in the scene) and
  ``near_far`` (depth bounds in the scene, null when unknown); null if unposed.

Object masks (optional, an addition readers without mask support ignore): with
``masks_file``, the manifest also holds ``masks_source`` (the mask folder ingested)
and ``mask_mean_fraction`` (the mean of the stored masks of the posed frames, null
if none), and each frame a ``mask`` entry: ``{"file", "sha256", "fraction"}`` (the
mask's file name in that folder, its sha256 and its mean) for a posed frame, null
for an unposed one (whose slot in ``masks.npy`` is zeros and means nothing).
Masks follow the images' pixels exactly (no rotation is ever applied to either);
a mask given at the raw active-area resolution is stored as its 2x2 mean, so
values are multiples of 1/4.

Every path in a manifest is relative to the dataset directory and is checked on
load never to escape it.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..rawio import RawnerfError, write_json
from .manifest import FORMAT_NAME, FORMAT_VERSION, IMAGES, MASKS, SATURATED, Frame, Manifest, Split

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "IMAGES",
    "MANIFEST",
    "MASKS",
    "SATURATED",
    "TRANSFORMS",
    "Dataset",
    "Frame",
    "Manifest",
    "load_dataset",
    "safe_child",
    "write_manifest",
]

MANIFEST = "manifest.json"
TRANSFORMS = "transforms.json"


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """A loaded dataset: the manifest and memory-mapped pixel arrays.

    Attributes:
        root: the dataset directory.
        manifest: the parsed ``manifest.json``.
        images: (N, H, W, 3) float16 memmap, binned linear camera RGB.
        saturated: (N, H, W) bool memmap.
        masks: (N, H, W) float16 memmap in [0, 1], the object fraction of each pixel
            (meaningful for posed frames only); None when ingested without masks.
    """

    root: Path
    manifest: Manifest
    images: np.ndarray
    saturated: np.ndarray
    masks: np.ndarray | None = None

    @property
    def frames(self) -> tuple[Frame, ...]:
        return self.manifest.frames

    def indices(self, split: Split) -> list[int]:
        """Indices of the posed frames in ``split`` ("train" or "test")."""
        return [i for i, f in enumerate(self.frames) if f.split == split and f.posed]

    def world_from_cam(self) -> np.ndarray:
        """(N, 4, 4) float32 camera-to-world poses (OpenGL axes); NaN for unposed frames."""
        out = np.full((len(self.frames), 4, 4), np.nan, dtype=np.float32)
        for i, f in enumerate(self.frames):
            if f.world_from_cam is not None:
                out[i] = f.world_from_cam
        return out


def safe_child(root: Path, relative: str) -> Path:
    """``root / relative``, refusing absolute paths and anything that escapes ``root``.

    Links are followed before the check (a link inside the dataset pointing out of it
    escapes too); ``os.path.realpath`` is used because ``Path.resolve`` raises on a
    link loop instead of returning a path.
    """
    if not isinstance(relative, str) or not relative:
        raise RawnerfError(root / MANIFEST, f"path {relative!r} in the manifest is not a file name")
    if os.path.isabs(relative) or relative.startswith("~"):
        raise RawnerfError(root / MANIFEST, f"path {relative!r} in the manifest is absolute")
    candidate = Path(os.path.realpath(root / relative))
    if not candidate.is_relative_to(os.path.realpath(root)):
        raise RawnerfError(root / MANIFEST, f"path {relative!r} in the manifest escapes the dataset directory")
    return candidate


def write_manifest(path: Path, manifest: Manifest) -> None:
    """Writes ``manifest`` to ``path`` atomically (strict JSON: a NaN in it is an error)."""
    write_json(path, manifest.to_json())


def load_dataset(root: str | os.PathLike[str]) -> Dataset:
    """Opens a dataset directory written by ``rawnerf-ingest``.

    Raises:
        RawnerfError: not a dataset, an unknown version, a missing or ill-typed
            manifest key, or arrays that disagree with the manifest.
    """
    root = Path(root)
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise RawnerfError(root, "not a rawnerf dataset (no manifest.json); make one with rawnerf-ingest")
    try:
        data: Any = json.loads(mpath.read_text())
    except (OSError, ValueError) as exc:
        raise RawnerfError(mpath, f"unreadable manifest ({exc})") from None
    manifest = Manifest.from_json(data, mpath)
    arrays = {}
    files = [("images_file", manifest.images_file), ("saturated_file", manifest.saturated_file)]
    if manifest.masks_file is not None:
        files.append(("masks_file", manifest.masks_file))
    for key, name in files:
        p = safe_child(root, name)
        try:
            arrays[key] = np.load(p, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise RawnerfError(p, f"unreadable array ({exc})") from None
    images, saturated, masks = arrays["images_file"], arrays["saturated_file"], arrays.get("masks_file")
    n = len(manifest.frames)
    h, w = manifest.image_shape
    if images.shape != (n, h, w, 3) or images.dtype != np.float16:
        raise RawnerfError(root / IMAGES, f"shape {images.shape} {images.dtype} disagrees with the manifest ({n}, {h}, {w}, 3) float16")
    if saturated.shape != (n, h, w) or saturated.dtype != np.bool_:
        raise RawnerfError(root / SATURATED, f"shape {saturated.shape} disagrees with the manifest ({n}, {h}, {w})")
    if masks is not None and (masks.shape != (n, h, w) or masks.dtype != np.float16):
        raise RawnerfError(
            root / manifest.masks_file,
            f"shape {masks.shape} {masks.dtype} disagrees with the manifest ({n}, {h}, {w}) float16",
        )
    return Dataset(root=root, manifest=manifest, images=images, saturated=saturated, masks=masks)
