"""The dataset as nerfstudio reads it: 8-bit sRGB images (and masks) of the posed frames, named by transforms.json.

nerfstudio's ``nerfstudio-data`` parser (``ns-train nerfacto --data DATASET``) reads
``DATASET/transforms.json`` and resolves every path in it against that folder; it
opens the images with PIL and wants 8-bit RGB at the size the JSON's ``w``/``h``
state. Ingest therefore writes, inside the dataset::

    images/NAME.png    (H, W, 3) uint8 sRGB of each posed frame, developed from its binned
                       raw (H, W: the binned size, as the intrinsics)
    masks/NAME.png     (H, W) uint8, 255 where any part of the pixel is the object, else 0
                       (only with --masks)

and ``transforms.json`` (:meth:`.posing.PosedFrames.write_transforms`) names them as ``file_path``
``images/NAME.png`` and ``mask_path`` ``masks/NAME.png``, with the split lists
``train_filenames`` (the manifest's train frames), ``val_filenames`` and
``test_filenames`` (both its test frames; without a test split, the train frames,
nerfstudio's ``--eval-mode all``: it cannot run with an empty evaluation set).

The develop (:func:`plan_scene_display`, then :mod:`rawnerf.isp` stage by stage) is
one for the whole scene, so a surface has the same code values in every frame, as
nerfstudio's photometric loss assumes:

- one colour transform: the as-shot one of the reference frame (the first posed
  frame of the reference exposure group that has one). The binned camera RGB of
  every frame is the same physical quantity, so one white balance keeps colours
  consistent even where the camera's as-shot white drifted between frames. EXR
  frames (linear Rec.709 already) and raws without colour metadata: identity.
- one exposure: each frame is divided by its relative exposure (a 4x longer shutter
  gets a quarter of the gain), and the scene's gain maps the median over the posed
  frames of their 97th percentiles (isp's auto exposure, measured on each frame's
  exposure-normalised linear Rec.709) to white. An auto exposure per frame would
  brighten the dark frames of a bracket until they no longer agree.
- highlights: saturated pixels go to white (isp stage 2); no tone map; sRGB curve.

The SfM proxies are not these images: they are block-averaged to
``--proxy-size``, denoised, and exposed frame by frame for feature matching.

nerfstudio's masks are single-channel 8-bit images in which 0 is ignored and any
other value is used; ours (``masks.npy``) are the fraction of each binned pixel that
is the object. A pixel any part of which is the object is kept: nerfstudio then
trains on the object, and none of it is lost at its rim.

Pixels are written as stored (sensor orientation, no EXIF rotation), like the
poses and intrinsics they go with. Every file is written atomically.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..isp.colour_dng import ColourTransform
from ..isp.develop import STATISTICS_PIXELS, DevelopParams, DevelopPlan, develop_display_codes, plan_develop
from ..rawio import RawnerfError, atomic_output
from .manifest import AsShotColour, Frame

IMAGES_DIR = "images"
MASKS_DIR = "masks"
#: The percentile of the scene's linear values that the shared exposure puts at white (isp's default).
WHITE_PERCENTILE = 97.0


def image_file(name: str) -> str:
    """The ``file_path`` of a frame's image, relative to the dataset (and so to transforms.json)."""
    return f"{IMAGES_DIR}/{name}.png"


def mask_file(name: str) -> str:
    """The ``mask_path`` of a frame's mask, relative to the dataset."""
    return f"{MASKS_DIR}/{name}.png"


@dataclasses.dataclass(frozen=True, eq=False)
class SceneDisplay:
    """The develop shared by every frame of a scene.

    Attributes:
        colour: binned camera RGB -> linear Rec.709 (white balance and matrix).
        gain: the exposure gain of a frame of relative exposure 1; a frame of
            relative exposure r gets ``gain / r``.
        reference: the frame whose colour transform is used ("" for identity).
    """

    colour: ColourTransform
    gain: float
    reference: str = ""

    def plan_for(self, frame: Frame) -> DevelopPlan:
        """The isp develop plan of one frame: the shared colour, the shared exposure over its own."""
        return DevelopPlan(
            colour=self.colour,
            exposure_gain=self.gain / frame.relative_exposure,
            exposure=f"scene exposure x{self.gain:.4g} / relative exposure {frame.relative_exposure:.4g}",
        )


def colour_of(develop: AsShotColour | None) -> ColourTransform:
    """A manifest ``develop`` record as the isp's :class:`ColourTransform` (identity for None)."""
    if develop is None:
        return ColourTransform.identity()
    return ColourTransform(
        wb_gains=develop.wb_gains, rec709_from_camera=develop.rec709_from_camera, method=develop.method,
        white_balance=develop.white_balance,
    )  # fmt: skip


def reference_frame(frames: Sequence[Frame], reference_group: int) -> Frame | None:
    """The posed frame whose colour the scene shares: the first of the reference group with a develop, else any."""
    coloured = [f for f in frames if f.posed and f.develop is not None]
    in_group = [f for f in coloured if f.exposure_group == reference_group]
    return (in_group or coloured or [None])[0]


def _statistics_sample(image: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32 regular-grid subsample of an (H, W, 3) image, about STATISTICS_PIXELS pixels.

    Strided straight from the memory map, so only the sampled rows are read.
    """
    step = max(1, int(math.sqrt(image.shape[0] * image.shape[1] / STATISTICS_PIXELS)))
    return np.asarray(image[::step, ::step], dtype=np.float32)


def plan_scene_display(images: np.ndarray, frames: Sequence[Frame], reference_group: int) -> SceneDisplay:
    """The shared develop of the posed ``frames`` (see the module docstring).

    Args:
        images: (N, H, W, 3) float16 binned camera RGB (the dataset's array, memory-mapped).
        frames: the N frames, in the array's order.
        reference_group: the exposure group relative exposures are against.
    """
    ref = reference_frame(frames, reference_group)
    colour = colour_of(None if ref is None else ref.develop)
    # isp's auto exposure of each frame, times its relative exposure: the gain that puts that
    # frame's 97th percentile at white if it had been shot at the reference exposure.
    gains = [
        plan_develop(_statistics_sample(images[k]), None, DevelopParams(auto_exposure_percentile=WHITE_PERCENTILE),
                     colour=colour, source=f.name).exposure_gain * f.relative_exposure
        for k, f in enumerate(frames)
        if f.posed
    ]  # fmt: skip
    return SceneDisplay(colour=colour, gain=float(np.median(gains)) if gains else 1.0, reference="" if ref is None else ref.name)


def mask_codes(fraction: np.ndarray) -> np.ndarray:
    """(H, W) object fraction in [0, 1] -> (H, W) uint8 nerfstudio mask: 255 where any of it is the object, else 0."""
    return np.where(np.asarray(fraction) > 0, np.uint8(255), np.uint8(0))


def write_mask_png(path: Path, codes: np.ndarray) -> None:
    """Writes an (H, W) uint8 mask as a single-channel 8-bit PNG, atomically (nerfstudio refuses RGB masks)."""
    from PIL import Image

    if codes.ndim != 2 or codes.dtype != np.uint8:
        raise ValueError(f"expected an (H, W) uint8 mask, got {codes.shape} {codes.dtype}")
    with atomic_output(path) as tmp:
        Image.fromarray(np.ascontiguousarray(codes)).save(tmp, format="PNG")


def write_png(path: Path, codes: np.ndarray) -> None:
    """Writes (H, W, 3) uint8 sRGB codes as PNG, atomically, compressed on the calling thread.

    Frames are encoded in parallel one per thread (:func:`write_display_frames`), so
    one thread each: starting the encoder's own threads for every small frame cost
    3-4x its compression. The bytes then do not depend on the machine's CPU count.
    """
    from ..isp.png import encode_png

    try:
        with atomic_output(path) as tmp:
            tmp.write_bytes(encode_png(codes, threads=1))
    except OSError as exc:
        raise RawnerfError(path, f"cannot write the file ({exc.strerror or exc})") from None


def write_display_frames(
    root: Path,
    images: np.ndarray,
    saturated: np.ndarray,
    masks: np.ndarray | None,
    frames: Sequence[Frame],
    display: SceneDisplay,
    progress: Callable[[str, int, int], None],
    workers: int = 0,
) -> int:
    """Writes ``images/NAME.png`` (and ``masks/NAME.png``) of every posed frame under ``root``; returns how many.

    Args:
        images: (N, H, W, 3) float16 binned camera RGB; saturated: (N, H, W) bool;
            masks: (N, H, W) float16 object fractions, or None.
        frames: the N frames, in the arrays' order.
        workers: frames developed at once (threads; 0: one per CPU).
    """
    from concurrent.futures import ThreadPoolExecutor

    posed = [k for k, f in enumerate(frames) if f.posed]
    (root / IMAGES_DIR).mkdir(parents=True, exist_ok=True)
    if masks is not None:
        (root / MASKS_DIR).mkdir(parents=True, exist_ok=True)

    def write(k: int) -> None:
        frame = frames[k]
        rgb = np.asarray(images[k], dtype=np.float32)
        codes = develop_display_codes(rgb, display.plan_for(frame), 8, saturated=np.asarray(saturated[k]))
        write_png(root / image_file(frame.name), codes)
        if masks is not None:
            write_mask_png(root / mask_file(frame.name), mask_codes(masks[k]))

    # numpy and zlib release the GIL. Each task returns nothing: only the frames being developed are in memory.
    with ThreadPoolExecutor(max(1, workers or os.cpu_count() or 1)) as pool:
        for done, _ in enumerate(pool.map(write, posed)):
            progress("nerfstudio images", done + 1, len(posed))
    return len(posed)


def nerfstudio_splits(frames: Sequence[Frame]) -> dict[str, list[str]]:
    """``train``/``val``/``test`` lists of image files of the posed ``frames`` (see the module docstring)."""
    train = [image_file(f.name) for f in frames if f.posed and f.split == "train"]
    test = [image_file(f.name) for f in frames if f.posed and f.split == "test"] or train
    return {"train": train, "val": test, "test": test}
