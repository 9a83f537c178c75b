"""What a develop input is, and loading it into camera RGB plus what the develop needs.

:func:`classify_input` sorts a path into an :data:`InputKind`; :func:`expand_inputs`
turns the command line's paths (files and folders) into a flat, sorted list of
developable files; :func:`load_input` opens one of them:

- ``"raw"``: a camera raw file (DNG, ARW, NEF, CR2, ...): read with
  :func:`rawnerf.rawio.read_raw` and binned to half-resolution camera RGB with
  its saturation mask and metadata.
- ``"exr"``: a linear EXR (a previous develop or a render): its pixels with an
  identity colour transform when it is Rec.709 (or says nothing), else the
  conversion its ``chromaticities`` call for; then only exposure, tone map and
  encoding apply.
- ``"directory"``: a folder; it expands to the raw and EXR files directly inside it.

New kinds (e.g. a trained run's directory) slot in as another kind with its own
loader.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal

import numpy as np

from ..rawio import RAW_SUFFIXES, REC709_CHROMATICITIES, Limits, Metadata, RawnerfError, bin_bayer, read_exr, read_raw
from .colour_dng import ColourTransform, rec709_from_rgb_space

InputKind = Literal["raw", "exr", "directory"]

EXR_SUFFIXES = frozenset({".exr"})


@dataclasses.dataclass(frozen=True, eq=False)
class LoadedInput:
    """One input, ready for :func:`rawnerf.isp.plan_develop`.

    Attributes:
        path: the file.
        kind: "raw" or "exr".
        rgb: (H, W, 3) float32 linear camera RGB (raw) or linear Rec.709 (EXR).
        saturated: (H, W) bool clipped-site mask (raw), None for EXR.
        metadata: capture metadata (raw), None for EXR.
        colour: the colour transform to use regardless of settings (identity for
            EXR), or None to derive it from the metadata.
        orientation: EXIF orientation of the pixels.
    """

    path: Path
    kind: InputKind
    rgb: np.ndarray
    saturated: np.ndarray | None
    metadata: Metadata | None
    colour: ColourTransform | None
    orientation: int = 1

    @property
    def megapixels(self) -> float:
        return self.rgb.shape[0] * self.rgb.shape[1] / 1e6


def classify_input(path: str | os.PathLike[str]) -> InputKind:
    """Says what ``path`` is: "directory", "exr" or "raw".

    Raises:
        RawnerfError: a missing path, or a file that is neither raw nor EXR by its suffix.
    """
    p = Path(path)
    if p.is_dir():
        return "directory"
    if not os.path.lexists(p):
        raise RawnerfError(p, "no such file or directory")
    # A broken link, a FIFO, ... is classified by its name: its reader says what is wrong.
    suffix = p.suffix.lower()
    if suffix in EXR_SUFFIXES:
        return "exr"
    if suffix in RAW_SUFFIXES:
        return "raw"
    raise RawnerfError(
        p, f"not a camera raw file or EXR (suffix {suffix or '(none)'!r}); expected .dng, .arw, .nef, .cr2, ... or .exr"
    )


def expand_inputs(paths: list[str | os.PathLike[str]]) -> list[tuple[Path, InputKind]]:
    """The developable files of ``paths``: files as given, folders expanded (not recursively, sorted).

    In a folder every non-hidden entry named like a raw or EXR counts, even a broken
    link or a FIFO: it then fails on its own line ("skipped") instead of vanishing
    silently. Sub-folders are not entered.

    Raises:
        RawnerfError: a missing path, an unsupported file given by name, or a
            folder with no raw or EXR file in it (or one that cannot be listed).
    """
    out: list[tuple[Path, InputKind]] = []
    for path in paths:
        kind = classify_input(path)
        if kind != "directory":
            out.append((Path(path), kind))
            continue
        try:
            children = sorted(Path(path).iterdir())
        except OSError as exc:
            raise RawnerfError(path, f"cannot list the folder ({exc.strerror or exc})") from None
        found = []
        for child in children:
            suffix = child.suffix.lower()
            if child.name.startswith(".") or child.is_dir():
                continue
            if suffix in RAW_SUFFIXES:
                found.append((child, "raw"))
            elif suffix in EXR_SUFFIXES:
                found.append((child, "exr"))
        if not found:
            raise RawnerfError(path, "folder holds no camera raw or EXR files")
        out.extend(found)
    return out


def colour_transform_of_exr(attributes: dict, path: str | os.PathLike[str] = "<exr>") -> ColourTransform:
    """Identity for a Rec.709 EXR (or one without ``chromaticities``, which means Rec.709); else a conversion.

    An EXR in another RGB space (ACES, Display P3, a camera's own primaries) is
    converted to linear Rec.709 D65 by its chromaticities, Bradford-adapting its white.
    """
    chroma = attributes.get("chromaticities")
    if chroma is None or np.allclose(np.asarray(chroma, dtype=np.float64), REC709_CHROMATICITIES, atol=1e-4):
        return ColourTransform.identity()
    try:
        matrix = rec709_from_rgb_space(chroma)
    except RawnerfError as exc:
        raise RawnerfError(path, f"EXR {exc.reason}") from None
    return ColourTransform(np.ones(3, np.float32), matrix.astype(np.float32), method="exr-chromaticities",
                           white_balance="EXR white -> D65")  # fmt: skip


def load_input(path: str | os.PathLike[str], kind: InputKind | None = None, *, limits: Limits = Limits()) -> LoadedInput:
    """Opens one raw or EXR file for developing (see the module docstring).

    Args:
        path: the file.
        kind: what it is (default: :func:`classify_input`).
        limits: file size and declared dimensions refused before decoding.

    Raises:
        RawnerfError: unreadable, damaged, too large or unsupported file (from the readers).
    """
    p = Path(path)
    kind = kind or classify_input(p)
    if kind == "raw":
        raw = read_raw(p, limits=limits)
        rgb, saturated = bin_bayer(raw)
        return LoadedInput(p, "raw", rgb, saturated, raw.metadata, None, _orientation(raw.metadata.orientation))
    if kind == "exr":
        rgb, attributes = read_exr(p, limits=limits)
        return LoadedInput(p, "exr", rgb, None, None, colour_transform_of_exr(attributes, p), 1)
    raise RawnerfError(p, "is a folder; expand it with expand_inputs first")


def _orientation(tag: int) -> int:
    """The EXIF orientation to apply; a value outside 1..8 (a damaged tag) means none, as in EXIF readers."""
    return tag if tag in range(1, 9) else 1
