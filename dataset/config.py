"""How to ingest a capture (:class:`IngestConfig`), as the user gives it.

Kept apart from :mod:`.ingest` so that ``rawnerf-ingest --help`` loads only this
and the input limits (:class:`rawnerf.rawio.limits.Limits`), not the decoders and SfM.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ..rawio.limits import Limits

PoseMode = Literal["auto", "sfm", "file"]


@dataclasses.dataclass(frozen=True)
class IngestConfig:
    """How to ingest a capture. ``rawnerf-ingest`` hands it to tyro as it is: each field's
    docstring is the help of its flag."""

    holdout_every: int = 8
    """Every Nth posed frame is held out for testing (0: no test split)."""
    poses: PoseMode = "auto"
    """auto: use a pose file when the folder has one, else SfM; sfm: always SfM; file: require a pose file."""
    exposure_time_s: Annotated[float | None, tyro.conf.arg(name="exposure-time")] = None
    """Shutter time in seconds for files whose metadata lacks it."""
    workers: int = 0
    """Decoding processes (0: one per CPU)."""
    min_registered: float = 0.5
    """Fail unless SfM poses at least this fraction of the frames."""
    proxy_max_side: Annotated[int, tyro.conf.arg(name="proxy-size")] = 1024
    """Longest side of the SfM proxy images, pixels."""
    strict: bool = False
    """Fail on the first unreadable file instead of skipping it with a warning."""
    overwrite: bool = False
    """Replace an existing output directory (only once the new one is complete)."""
    limits: Annotated[Limits, tyro.conf.OmitArgPrefixes] = Limits()
    """File size and declared dimensions refused before decoding."""
    masks: Annotated[Path | None, tyro.conf.arg(metavar="DIR")] = None
    """Folder of object masks, one per image named by its stem (IMG_0001.ARW -> IMG_0001.png, .tif or .jpg): nonzero
    pixels are the object (alpha 0 never is; JPEG: at least half of white). At the binned size (half the raw's) or at
    the raw's active area (2x2 mean kept as a fraction); stored pixels as they are, EXIF orientation not applied.
    Every posed image needs one; all-empty or all-full masks are refused."""
    sfm_threads: Annotated[int, tyro.conf.Suppress] = -1
    """COLMAP threads (-1: all cores; 1: slower but reproducible; tests and benches set it)."""
