"""Named capture presets: which scene, rig, sensor and exposures a synthetic capture uses.

A :class:`Preset` is a frozen, flat record; :func:`preset_by_name` looks one up
and ``dataclasses.replace`` changes any field (the ``rawnerf-synth`` options do
exactly that). Sizes are of the *mosaic* (the active area); binned images are
half of it.

- ``dark-room``: forward-facing, the room at night, ISO 12800: the median signal
  is ~2 % of white and a site collects a few electrons, so frames are very
  noisy; three small lamps saturate. Sensor margins around the active area.
- ``hdr-bracket``: forward-facing, the room by day, shutter bracketed over 8
  stops (1/64 s to 4 s, cycling across frames): the shortest frames hold the
  lamps and window, the longest (1 s and up) saturate there and expose the
  shadows; a hidden per-frame, per-channel miscalibration of +-5 %.
- ``orbit``: a 360 degree orbit around the tabletop scene, 1/2 s at ISO 800.
- ``transients``: forward-facing, the room by day; four frames each show a
  coloured bar (a different one each) that no other frame shows.

Every preset renders each site as a camera forms it (``site_samples`` rays over
the site's footprint, a Gaussian lens PSF of ``psf_sigma`` sites); set both to
1 and 0 for point-sampled truths.

The presets deliberately differ in CFA phase and margins, so a pipeline that
hard-codes RGGB or ignores the DNG ActiveArea fails on some of them.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, get_args

from ..rawio import RawnerfError
from .camera import Sensor

PresetName = Literal["dark-room", "hdr-bracket", "orbit", "transients"]
PRESET_NAMES: tuple[str, ...] = get_args(PresetName)
CFA_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
#: Largest mosaic side accepted (a guard against typos, not a limit of the model).
MAX_SIDE = 8192


@dataclasses.dataclass(frozen=True)
class Preset:
    """Everything that defines a synthetic capture except its seed."""

    name: str
    scene: str  # a name of rawnerf.synth.scenes.SCENE_NAMES
    description: str
    views: int = 24  # train frames written to raw/
    test_views: int = 4  # held-out views with ground truth only
    width: int = 512  # mosaic (active area) width, px, even
    height: int = 384  # mosaic height, px, even
    shutter_s: float = 1 / 60  # base shutter, s
    iso: float = 100.0
    f_number: float = 2.8
    bracket_stops: tuple[float, ...] = (0.0,)  # EV added to the base shutter, cycled over frames
    miscalibration: float = 0.0  # amplitude a: true channel exposure x U(1 - a, 1 + a), frame 0 exact
    transients: int = 0  # frames that each show their own coloured bar
    # Share of its frame each transient covers: 0 = a bar 10-30 % of the view wide across it;
    # above 0, a square patch of that share of the view (the analysis bench sizes them so).
    transient_share: float = 0.0
    jpeg: bool = True  # write camera-processed previews to jpg/
    # How a site collects light (synth.render.render_sensor_radiance): s x s rays over
    # its footprint, then a Gaussian lens PSF of psf_sigma sites (FWHM ~1.2 sites), so
    # edges are as soft as a camera records them, not one-site steps.
    site_samples: int = 2
    psf_sigma: float = 0.5
    sensor: Sensor = dataclasses.field(default_factory=Sensor)


PRESETS: tuple[Preset, ...] = (
    Preset(
        name="dark-room",
        scene="room-night",
        description="forward-facing room at night, ISO 12800, very noisy, small bright lamps",
        shutter_s=1 / 80,
        iso=12800.0,
        f_number=2.8,
        sensor=Sensor(margins=(8, 12, 4, 6)),
    ),
    Preset(
        name="hdr-bracket",
        scene="room",
        description="forward-facing room by day, shutter bracketed 1/64 s to 4 s (8 stops)",
        shutter_s=1 / 64,
        iso=100.0,
        f_number=4.0,
        bracket_stops=(0.0, 2.0, 4.0, 6.0, 8.0),
        miscalibration=0.05,
        views=25,
        sensor=Sensor(cfa_pattern="GRBG"),
    ),
    Preset(
        name="orbit",
        scene="tabletop",
        description="360 degree orbit around objects on a plinth, 1/2 s at ISO 800",
        views=36,
        shutter_s=1 / 2,
        iso=800.0,
        f_number=2.8,
        sensor=Sensor(cfa_pattern="BGGR", margins=(2, 2, 2, 2)),
    ),
    Preset(
        name="transients",
        scene="room",
        description="forward-facing room by day; a few frames each show their own coloured bar",
        shutter_s=1 / 8,
        iso=800.0,
        f_number=2.0,
        transients=4,
        sensor=Sensor(cfa_pattern="GBRG", margins=(3, 5, 1, 1)),
    ),
)


def preset_by_name(name: str) -> Preset:
    """The preset called ``name``; a :class:`RawnerfError` listing the choices otherwise."""
    for p in PRESETS:
        if p.name == name:
            return p
    raise RawnerfError(None, f"unknown scene preset {name!r}; choose one of: {', '.join(PRESET_NAMES)}")


def check_preset(preset: Preset) -> None:
    """Raises :class:`RawnerfError` saying what is wrong with an edited preset."""
    from .scenes import SCENE_NAMES

    problems = []
    if preset.scene not in SCENE_NAMES:
        problems.append(f"scene {preset.scene!r} is not one of {', '.join(SCENE_NAMES)}")
    if preset.views < 1:
        problems.append(f"views must be at least 1, got {preset.views}")
    if preset.test_views < 0:
        problems.append(f"test views must be >= 0, got {preset.test_views}")
    for label, side in (("width", preset.width), ("height", preset.height)):
        if side < 8 or side % 2 or side > MAX_SIDE:
            problems.append(f"{label} must be even and in 8..{MAX_SIDE}, got {side}")
    for label, value in (("shutter", preset.shutter_s), ("ISO", preset.iso), ("f-number", preset.f_number)):
        if not value > 0:
            problems.append(f"{label} must be positive, got {value}")
    if not 1 <= preset.site_samples <= 8:
        problems.append(f"site samples must be in 1..8 rays per site side, got {preset.site_samples}")
    if not 0 <= preset.psf_sigma <= 4:
        problems.append(f"PSF sigma must be in [0, 4] sites, got {preset.psf_sigma}")
    if not preset.bracket_stops:
        problems.append("bracket stops must list at least one EV offset (0 for none)")
    if not 0 <= preset.miscalibration < 0.5:
        problems.append(f"miscalibration amplitude must be in [0, 0.5), got {preset.miscalibration}")
    if not 0 <= preset.transients <= preset.views:
        problems.append(
            f"transients must be between 0 and the number of views ({preset.views}), got {preset.transients}"
        )
    if not 0 <= preset.transient_share <= 0.5:
        problems.append(f"transient share must be in [0, 0.5] of a frame, got {preset.transient_share}")
    s = preset.sensor
    if s.cfa_pattern not in CFA_PATTERNS:
        problems.append(f"CFA pattern {s.cfa_pattern!r} is not one of {', '.join(CFA_PATTERNS)}")
    if len(s.margins) != 4 or any(m < 0 for m in s.margins):
        problems.append(f"margins must be four values >= 0 (top left bottom right), got {s.margins}")
    if problems:
        raise RawnerfError(None, "; ".join(problems))
