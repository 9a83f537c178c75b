"""Relative exposure and exposure groups of a capture.

The linear signal a sensor records is proportional to scene radiance times the
*exposure* of the frame:

    exposure = shutter_s * (ISO / 100) / f_number**2

(shutter x analog gain x aperture area). RawNeRF renders one radiance field and
multiplies it by each frame's exposure relative to a reference frame, so frames
shot with different settings map onto the same radiance. The reference code uses
the shutter alone (and so breaks when ISO or aperture vary); ``BaselineExposure`` is
a per-camera rendering hint, constant within a capture, and is left out.

Frames with the same (shutter, ISO, f-number) form an *exposure group*; RawNeRF
learns one per-channel correction per group (real shutters are not exact), with the
reference group fixed to no correction. The reference group is the one with most
frames (ties: the longest exposure), and relative exposures are expressed against
it, so the common case has relative exposure 1.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence


@dataclasses.dataclass(frozen=True)
class ExposureSettings:
    """One frame's exposure settings; None where the file did not say."""

    shutter_s: float
    iso: float | None = None
    f_number: float | None = None


@dataclasses.dataclass(frozen=True)
class ExposurePlan:
    """Relative exposures (N,) and group index (N,) of a capture, and its reference group."""

    relative: tuple[float, ...]
    group: tuple[int, ...]
    reference_group: int
    group_settings: tuple[ExposureSettings, ...]

    @property
    def num_groups(self) -> int:
        return len(self.group_settings)

    @property
    def stops_spanned(self) -> float:
        """log2 of the largest over the smallest relative exposure."""
        return math.log2(max(self.relative) / min(self.relative))


def absolute_exposure(s: ExposureSettings, default_iso: float, default_f_number: float) -> float:
    """shutter x ISO/100 / N^2, with missing ISO / f-number taken from the capture's usual value."""
    iso = s.iso if s.iso is not None else default_iso
    f = s.f_number if s.f_number is not None else default_f_number
    return s.shutter_s * (iso / 100.0) / (f * f)


def _key(s: ExposureSettings) -> tuple[float, float, float]:
    # Rounded so that 1/640 s stored as 0.0015625 or as a float32 falls in one group.
    return (round(math.log2(s.shutter_s), 3), round(s.iso or 0.0, 1), round(s.f_number or 0.0, 2))


def plan_exposures(settings: Sequence[ExposureSettings]) -> ExposurePlan:
    """Groups frames by settings and expresses their exposures against the reference group."""
    if not settings:
        raise ValueError("no frames")
    isos = [s.iso for s in settings if s.iso is not None]
    fs = [s.f_number for s in settings if s.f_number is not None]
    default_iso = sorted(isos)[len(isos) // 2] if isos else 100.0
    default_f = sorted(fs)[len(fs) // 2] if fs else 1.0
    keys: dict[tuple[float, float, float], int] = {}
    group_settings: list[ExposureSettings] = []
    group: list[int] = []
    for s in settings:
        k = _key(s)
        if k not in keys:
            keys[k] = len(group_settings)
            group_settings.append(s)
        group.append(keys[k])
    absolute = [absolute_exposure(s, default_iso, default_f) for s in settings]
    counts = [group.count(g) for g in range(len(group_settings))]
    group_abs = [absolute_exposure(s, default_iso, default_f) for s in group_settings]
    reference = max(range(len(group_settings)), key=lambda g: (counts[g], group_abs[g]))
    ref_abs = group_abs[reference]
    return ExposurePlan(
        relative=tuple(a / ref_abs for a in absolute),
        group=tuple(group),
        reference_group=reference,
        group_settings=tuple(group_settings),
    )
