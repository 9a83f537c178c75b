"""The on-disk dataset that ``rawnerf-ingest`` writes and ``rawnerf-train`` reads.

Layout of a dataset directory::

    manifest.json      versioned description (below); the only file a reader must parse
    images.npy         (N, H, W, 3) float16 binned linear camera RGB, 0 = black, 1 = white,
                       negatives kept (noise below black); memory-mapped on load
    saturated.npy      (N, H, W) bool, True where a site of the 2x2 tile reached white
    masks.npy          (N, H, W) float16 in [0, 1], the fraction of each pixel that is the
                       object; only when ingested with --masks (``masks_file`` in the manifest)
    transforms.json    the poses in nerfstudio's conventions, for other tools
    sfm/               SfM proxies, database and log (only when SfM was run)

``H, W`` are the *binned* (half-resolution) sizes; intrinsics in the manifest are
for that resolution. Arrays are ``.npy`` (no pickles: loaded with
``allow_pickle=False``). float16 keeps about 3 significant digits, far finer than
the shot noise of any real pixel, and halves the size of float32.

``manifest.json`` (``version`` 1) holds, per image: the name, the source file
relative to the capture, its sha256, the split, exposure settings, relative exposure
and exposure group, CFA pattern and levels, the develop matrix (camera RGB ->
linear sRGB, white balance folded in) and, if posed, ``world_from_cam`` (4x4,
OpenGL axes) and near/far bounds. Scene-wide: intrinsics, rig type, scene bounds,
the normalisation applied to the poses, the dropped images with reasons, timings.

Object masks (optional, an addition readers without mask support ignore): with
``masks_file``, the manifest also holds ``masks_source`` (the mask folder ingested)
and ``mask_mean_fraction`` (the mean of the stored masks of the posed frames), and
each frame a ``mask`` entry: ``{"file", "sha256", "fraction"}`` for a posed frame,
null for an unposed one (whose slot in ``masks.npy`` is zeros and means nothing).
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

from ..rawio import RawnerfError

FORMAT_NAME = "rawnerf-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
IMAGES = "images.npy"
SATURATED = "saturated.npy"
MASKS = "masks.npy"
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
    manifest: dict[str, Any]
    images: np.ndarray
    saturated: np.ndarray
    masks: np.ndarray | None = None

    @property
    def frames(self) -> list[dict[str, Any]]:
        return self.manifest["images"]

    def indices(self, split: str) -> list[int]:
        """Indices of the posed frames in ``split`` ("train" or "test")."""
        return [i for i, f in enumerate(self.frames) if f["split"] == split and f.get("world_from_cam") is not None]

    def world_from_cam(self) -> np.ndarray:
        """(N, 4, 4) float32 camera-to-world poses (OpenGL axes); NaN for unposed frames."""
        out = np.full((len(self.frames), 4, 4), np.nan, dtype=np.float32)
        for i, f in enumerate(self.frames):
            if f.get("world_from_cam") is not None:
                out[i] = np.asarray(f["world_from_cam"], dtype=np.float32)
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


def write_manifest(path: Path, manifest: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)


def load_dataset(root: str | os.PathLike[str]) -> Dataset:
    """Opens a dataset directory written by ``rawnerf-ingest``.

    Raises:
        RawnerfError: not a dataset, an unknown version, or arrays that disagree
            with the manifest.
    """
    root = Path(root)
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise RawnerfError(root, "not a rawnerf dataset (no manifest.json); make one with rawnerf-ingest")
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, ValueError) as exc:
        raise RawnerfError(mpath, f"unreadable manifest ({exc})") from None
    if manifest.get("format") != FORMAT_NAME:
        raise RawnerfError(mpath, "not a rawnerf dataset manifest")
    if manifest.get("version") != FORMAT_VERSION:
        raise RawnerfError(
            mpath, f"dataset format version {manifest.get('version')} is not {FORMAT_VERSION}; re-run rawnerf-ingest"
        )
    arrays = {}
    files = [
        ("images_file", manifest.get("images_file", IMAGES)),
        ("saturated_file", manifest.get("saturated_file", SATURATED)),
    ]
    if manifest.get("masks_file") is not None:
        files.append(("masks_file", manifest["masks_file"]))
    for key, name in files:
        p = safe_child(root, name)
        try:
            arrays[key] = np.load(p, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise RawnerfError(p, f"unreadable array ({exc})") from None
    images, saturated, masks = arrays["images_file"], arrays["saturated_file"], arrays.get("masks_file")
    n = len(manifest["images"])
    h, w = manifest["image_shape"]
    if images.shape != (n, h, w, 3) or images.dtype != np.float16:
        raise RawnerfError(root / IMAGES, f"shape {images.shape} {images.dtype} disagrees with the manifest ({n}, {h}, {w}, 3) float16")
    if saturated.shape != (n, h, w) or saturated.dtype != np.bool_:
        raise RawnerfError(root / SATURATED, f"shape {saturated.shape} disagrees with the manifest ({n}, {h}, {w})")
    if masks is not None and (masks.shape != (n, h, w) or masks.dtype != np.float16):
        raise RawnerfError(
            root / manifest["masks_file"],
            f"shape {masks.shape} {masks.dtype} disagrees with the manifest ({n}, {h}, {w}) float16",
        )
    return Dataset(root=root, manifest=manifest, images=images, saturated=saturated, masks=masks)
