"""Finding the inputs of a capture folder and recognising known layouts.

Raw files are recognised by extension, in any case (``.dng``, ``.DNG``, ``.Arw``),
either directly in the capture folder or in a ``raw/`` sub-folder (the layout of the
RawNeRF reference scenes and of ``rawnerf-synth`` captures). EXRs are linear images
already; a capture holds raws or EXRs, not a mix: EXRs beside raws are left out,
each with a reason in :attr:`Capture.ignored` (ingest reports them as warnings).

Every entry named like an image counts, whatever it is: a broken link, a link loop,
a FIFO or a folder named ``IMG_1.dng`` becomes an input that fails to decode and is
skipped with a warning naming it, rather than disappearing without a word. Entries
are only listed here, never opened.

Pose files recognised beside the images (the first found wins, in this order):
``sparse/0`` (a COLMAP model), ``poses_bounds.npy`` (LLFF), ``transforms.json``
(nerfstudio). A camera JPEG with the same stem as a raw (``IMG_1.ARW`` and
``IMG_1.JPG``, or ``jpg/IMG_1.jpg``) is used for SfM instead of a proxy developed
from the raw.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Literal

from ..rawio import RAW_SUFFIXES, RawnerfError

EXR_EXTENSIONS = frozenset({".exr"})
JPEG_EXTENSIONS = (".jpg", ".jpeg", ".JPG", ".JPEG", ".Jpg")

PoseSource = Literal["colmap", "llff", "transforms"]


@dataclasses.dataclass(frozen=True)
class Capture:
    """What a capture folder holds."""

    root: Path
    images: tuple[Path, ...]  # raws or EXRs, naturally sorted
    kind: Literal["raw", "exr"]
    pose_file: Path | None  # sparse/0, poses_bounds.npy or transforms.json
    pose_source: PoseSource | None
    jpegs: dict[str, Path]  # image stem -> camera JPEG beside it
    ignored: tuple[tuple[Path, str], ...] = ()  # files named like images but left out, with the reason


def _natural_key(p: Path) -> list[object]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def _files_in(folder: Path) -> list[Path]:
    """The regular files in ``folder`` (none when it is missing or cannot be listed: for optional folders)."""
    try:
        return [p for p in folder.iterdir() if p.is_file()]
    except OSError:
        return []


def _entries_in(folder: Path) -> list[Path]:
    """Every entry of a capture folder (files, links, FIFOs, folders): the caller picks by suffix."""
    try:
        return list(folder.iterdir())
    except OSError as exc:
        raise RawnerfError(folder, f"cannot list the capture folder ({exc.strerror or exc})") from None


def find_capture(root: str | Path) -> Capture:
    """Scans ``root`` for raws or EXRs, pose files and camera JPEGs.

    Raises:
        RawnerfError: the folder does not exist or holds no raw or EXR file.
    """
    root = Path(root)
    if not root.is_dir():
        raise RawnerfError(root, "no such capture folder")
    folders = [root / "raw", root] if (root / "raw").is_dir() else [root]
    raws: list[Path] = []
    exrs: list[Path] = []
    for folder in folders:
        for p in _entries_in(folder):
            ext = p.suffix.lower()
            if ext in RAW_SUFFIXES:
                raws.append(p)
            elif ext in EXR_EXTENSIONS:
                exrs.append(p)
        if raws or exrs:
            break
    if not raws and not exrs:
        raise RawnerfError(
            root, f"no raw or EXR files found (looked for {', '.join(sorted(RAW_SUFFIXES)[:6])}, ... and .exr, also in raw/)"
        )
    kind: Literal["raw", "exr"] = "raw" if raws else "exr"
    images = tuple(sorted(raws or exrs, key=_natural_key))
    ignored = tuple(
        (p, "an EXR beside raw files: a capture holds raws or EXRs, not both; ingest the EXRs on their own")
        for p in (sorted(exrs, key=_natural_key) if raws else [])
    )
    pose_file: Path | None = None
    pose_source: PoseSource | None = None
    for candidate, source in (
        (root / "sparse" / "0", "colmap"),
        (root / "poses_bounds.npy", "llff"),
        (root / "transforms.json", "transforms"),
    ):
        if candidate.exists():
            pose_file, pose_source = candidate, source  # type: ignore[assignment]
            break
    jpegs: dict[str, Path] = {}
    stems = {p.stem for p in images}
    for folder in (images[0].parent, root / "jpg", root / "images"):
        for p in _files_in(folder):
            if p.suffix in JPEG_EXTENSIONS and p.stem in stems and p.stem not in jpegs:
                jpegs[p.stem] = p
    return Capture(root=root, images=images, kind=kind, pose_file=pose_file, pose_source=pose_source, jpegs=jpegs,
                   ignored=ignored)  # fmt: skip
