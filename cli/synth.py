"""``rawnerf-synth``: write a synthetic raw capture with exact ground truth.

    rawnerf-synth OUT_DIR --scene dark-room [--views 40 --width 512 --height 384 --seed 1 ...]
    rawnerf-synth OUT_DIR --mask-objects ball crate     # also OUT_DIR/masks/, for rawnerf-ingest --masks
    rawnerf-synth OUT_DIR --focus-distance 3 --aperture 0.05   # also thin-lens truth, NAME_defocus.exr

A thin wrapper over :func:`rawnerf.synth.make_capture`: the named preset gives
every default, each option given replaces one field. ``--mask-objects`` then
writes :func:`rawnerf.synth.capture.write_object_masks`; its names are checked
against the scene before anything is rendered. ``--focus-distance`` and ``--aperture``
(metres, the scene's units) then write :func:`rawnerf.synth.capture.write_defocus_truth`
for the held-out views (or all). Bad input (an unknown
preset, an impossible option, an OUT_DIR in the way) is printed on one line and
exits with status 1.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ..poses.lens import ThinLens
from ..rawio import RawnerfError
from ..synth.capture import CapturePlan, check_object_names
from ..synth.presets import Preset, PresetName, preset_by_name

#: Options left out keep the preset's value; say so in --help instead of "None".
_FROM_PRESET = tyro.conf.arg(help_behavior_hint="(default: the preset's)")


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Write a synthetic raw capture (DNGs, previews, exact ground truth) to OUT_DIR.

    Presets: dark-room (forward-facing, night, ISO 12800, very noisy); hdr-bracket (forward-facing, 1/64 s to 4 s
    brackets); orbit (360 degrees around a tabletop); transients (forward-facing, one-frame coloured bars).
    """

    out_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="OUT_DIR")]
    """Directory to create (must not exist or be empty, unless --overwrite)."""
    scene: PresetName = "dark-room"
    """Capture preset."""
    seed: int = 0
    """Seed of the rig jitter, noise, miscalibration and transients."""
    views: Annotated[int | None, _FROM_PRESET] = None
    """Train frames written to raw/."""
    test_views: Annotated[int | None, _FROM_PRESET] = None
    """Held-out views with ground truth only."""
    width: Annotated[int | None, _FROM_PRESET] = None
    """Mosaic (active area) width in pixels, even."""
    height: Annotated[int | None, _FROM_PRESET] = None
    """Mosaic height in pixels, even."""
    iso: Annotated[float | None, _FROM_PRESET] = None
    """ISO of every frame."""
    shutter: Annotated[float | None, _FROM_PRESET] = None
    """Base shutter time in seconds (the shortest frame of a bracket)."""
    f_number: Annotated[float | None, _FROM_PRESET] = None
    """Aperture f-number."""
    bracket_stops: Annotated[tuple[float, ...] | None, _FROM_PRESET] = None
    """EV offsets from the base shutter, cycled over frames (e.g. 0 2 4 6)."""
    cfa_pattern: Annotated[Literal["RGGB", "BGGR", "GRBG", "GBRG"] | None, _FROM_PRESET] = None
    """Bayer phase of the active area's top-left tile."""
    margins: Annotated[tuple[int, int, int, int] | None, _FROM_PRESET] = None
    """Sensor margins around the active area: top left bottom right, pixels."""
    miscalibration: Annotated[float | None, _FROM_PRESET] = None
    """Amplitude a of the hidden per-frame, per-channel exposure error, U(1-a, 1+a)."""
    transients: Annotated[int | None, _FROM_PRESET] = None
    """Frames that each show their own coloured occluder."""
    transient_share: Annotated[float | None, _FROM_PRESET] = None
    """Share of its frame each occluder covers: 0 = a bar 10-30 % of the view wide; above 0, a
    square patch of that share (e.g. 0.03)."""
    site_samples: Annotated[int | None, _FROM_PRESET] = None
    """Rays per site side that each site averages over its footprint (1 = point sampling)."""
    psf_sigma: Annotated[float | None, _FROM_PRESET] = None
    """Gaussian lens PSF, standard deviation in sites (0 = none)."""
    jpeg: bool = True
    """Write camera-processed JPEG previews to jpg/."""
    overwrite: bool = False
    """Replace a non-empty OUT_DIR (only once the new capture is complete)."""
    threads: Annotated[int, tyro.conf.arg(help_behavior_hint="(default: CPU count, at most 4)")] = 0
    """Views simulated in parallel; 0 picks automatically."""
    mask_objects: Annotated[tuple[str, ...] | None, tyro.conf.arg(metavar="NAME [NAME ...]")] = None
    """Also write OUT_DIR/masks/IMG_*.png (255 where these objects are seen, e.g. ball crate) for
    rawnerf-ingest --masks."""
    focus_distance: float | None = None
    """With --aperture: also write thin-lens (depth of field) truth, ground_truth/*/NAME_defocus.exr,
    focused at this camera depth, metres (a trained run's renders use the dataset's normalised units:
    metres x the manifest's normalisation scale)."""
    aperture: float | None = None
    """Lens radius in metres for the thin-lens truth (with --focus-distance)."""
    lens_samples: int = 64
    """Rays per site over the lens for the thin-lens truth (its cost grows in proportion)."""
    defocus_views: Literal["test", "all"] = "test"
    """Views that get thin-lens truth: the held-out test views, or every view."""


def preset_from_config(config: SynthConfig) -> Preset:
    """The preset named by ``config.scene`` with every given option applied."""
    preset = preset_by_name(config.scene)
    fields = {
        "views": config.views,
        "test_views": config.test_views,
        "width": config.width,
        "height": config.height,
        "iso": config.iso,
        "shutter_s": config.shutter,
        "f_number": config.f_number,
        "bracket_stops": config.bracket_stops,
        "miscalibration": config.miscalibration,
        "transients": config.transients,
        "transient_share": config.transient_share,
        "site_samples": config.site_samples,
        "psf_sigma": config.psf_sigma,
    }
    changes = {k: v for k, v in fields.items() if v is not None}
    if config.transients is None and config.views is not None:
        # Fewer views than the preset's transient frames: one transient per view at most.
        changes["transients"] = min(preset.transients, config.views)
    sensor_changes = {
        k: v for k, v in (("cfa_pattern", config.cfa_pattern), ("margins", config.margins)) if v is not None
    }
    return dataclasses.replace(
        preset, **changes, jpeg=config.jpeg, sensor=dataclasses.replace(preset.sensor, **sensor_changes)
    )


def run(config: SynthConfig) -> int:
    """Writes the capture and prints a summary; returns the exit status."""
    from ..synth import make_capture, plan_capture
    from ..synth.capture import write_defocus_truth, write_object_masks

    try:
        preset = preset_from_config(config)
        lens = lens_from_config(config)
        start = time.perf_counter()
        scene = None
        if config.mask_objects is not None:
            plan = plan_capture(preset, config.seed)
            scene = plan.scene
            _check_object_names(plan, config.mask_objects)
        summary = make_capture(
            config.out_dir, preset, config.seed, overwrite=config.overwrite, threads=config.threads or None, scene=scene
        )
        masks = None
        if config.mask_objects is not None:
            masks = write_object_masks(summary.out_dir, config.mask_objects)
        defocus: list[Path] = []
        if lens is not None:
            plan = plan_capture(preset, config.seed, scene)
            views = plan.test_frames if config.defocus_views == "test" else plan.frames + plan.test_frames
            defocus = write_defocus_truth(summary.out_dir, plan, lens, views)
    except RawnerfError as exc:
        print(f"rawnerf-synth: error: {exc}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - start
    print(
        f"wrote {summary.out_dir}: preset {preset.name} (seed {config.seed}), {summary.frames} raw frames "
        f"{preset.width}x{preset.height}, {summary.test_frames} test views, {summary.files} files in {elapsed:.1f} s"
    )
    print(f"manifest: {summary.manifest}")
    if masks is not None:
        print(f"masks of {', '.join(config.mask_objects or ())}: {masks}")
    if lens is not None:
        print(f"thin-lens truth (focus {lens.focus_distance:g} m, aperture radius {lens.aperture_radius:g} m, "
              f"{lens.samples} rays a site): {len(defocus)} views, ground_truth/*/NAME_defocus.exr")  # fmt: skip
    return 0


def lens_from_config(config: SynthConfig) -> ThinLens | None:
    """The thin lens of the truth (metres), or None; refuses half a lens or impossible values."""
    if config.focus_distance is None and config.aperture is None:
        return None
    if config.focus_distance is None or config.aperture is None:
        raise RawnerfError(None, "thin-lens truth needs both --focus-distance and --aperture")
    try:
        return ThinLens(config.focus_distance, config.aperture, config.lens_samples)
    except ValueError as exc:
        raise RawnerfError(None, str(exc)) from None


def _check_object_names(plan: CapturePlan, names: tuple[str, ...]) -> None:
    """Refuses mask object names the capture will not have (as write_object_masks would, but before rendering)."""
    known = [o.name for o in plan.scene.objects] + [f.transient.name for f in plan.frames if f.transient is not None]
    check_object_names(names, known, None, "--mask-objects")


def main(argv: list[str] | None = None) -> None:
    config = tyro.cli(SynthConfig, args=argv, prog="rawnerf-synth")
    sys.exit(run(config))


if __name__ == "__main__":
    main()
