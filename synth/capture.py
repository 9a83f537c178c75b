"""Writing a whole synthetic capture: raw frames, previews and exact ground truth.

:func:`make_capture` renders a :class:`~rawnerf.synth.presets.Preset` with a seed
into a directory (written under a temporary name and renamed when complete):

    OUT_DIR/
      capture.json                 manifest: preset, seed, sensor, colour, objects,
                                   every frame's exposure, miscalibration, transient
      raw/IMG_0000.dng ...         the train frames (what a pipeline may read)
      jpg/IMG_0000.jpg ...         camera-processed previews (half size), if asked
      ground_truth/
        cameras.json               intrinsics (mosaic and binned) and OpenGL
                                   camera-to-world poses of train and test views
        miscalibration.json        the true per-frame, per-channel exposure factors
        train/IMG_0000_*           per train frame, see below
        test/TEST_0000_*           per held-out view (not in raw/), see below

Every one of these names is defined in :mod:`.files`; readers ask
:func:`~rawnerf.synth.files.capture_files` for them instead of spelling them.

Per view, every ground-truth image is at the *binned* (half) resolution, the
resolution of ``bin_bayer(read_raw(dng))``:

- ``*_camera_rgb.exr``: (H/2, W/2, 3) float32 clean camera RGB, normalised like
  the binned raw (0 black, 1 white): the exact noise-free expectation of
  ``bin_bayer(read_raw(dng))`` where no site saturates, with the frame's true
  miscalibration and transient in it. It is *not* clipped at 1 (HDR). For test
  views: at the reference exposure (the preset's base shutter, ISO and aperture,
  as frame 0), no miscalibration, no transient.
- ``*_camera_rgb_clipped.exr``: the same, with each *site* clipped at white before
  binning, as the sensor clips: the noise-free expectation of the binned raw
  everywhere, saturated tiles included (a tile with one saturated green site
  reads (1 + g) / 2 in green, not min(g_mean, 1)). The reference for scoring.
- ``*_rec709.exr``: (H/2, W/2, 3) float32 scene-linear Rec.709 radiance times
  the frame's nominal exposure scale (no miscalibration), the 2x2 mean of the
  full-resolution render: what an exact develop (white balance by AsShotNeutral,
  inverse ColorMatrix) of the binned raw recovers, up to the mosaic's sampling.
- ``*_depth_z.exr`` and ``*_depth_ray.exr``: (H/2, W/2, 1) float32 z depth along
  the camera's -z axis and distance from the camera centre, metres, through
  each binned pixel's centre (the binned camera of ``cameras.json``).
- ``*_object_ids.png``: 8-bit object id of the surface seen at each binned pixel
  centre; ``capture.json`` "objects" names them (ids >= 200 are transients).
- ``*_transient_mask.png``: 8-bit 255 where the frame's transient bar is seen;
  only for frames that have one.
- ``*_defocus.exr``: only when asked for (:func:`write_defocus_truth`,
  ``rawnerf-synth --focus-distance --aperture``): the view through a thin lens, as
  ``*_camera_rgb.exr`` is (clean binned camera RGB, unclipped), of the static scene
  (no transient) at the reference exposure with no miscalibration, whatever the
  frame's own: the truth a defocused render of a trained run (which renders the
  static field at the reference exposure) is scored against.

How the radiance is sampled: each mosaic site integrates the light over its own
footprint (the preset's ``site_samples`` x ``site_samples`` rays, then its lens
PSF of ``psf_sigma`` sites; see :func:`~rawnerf.synth.render.render_sensor_radiance`),
so the R, G and B of one binned pixel come from slightly different places, as on a
real sensor, and edges are as soft as a camera's; depth and ids are point samples
cast through the binned pixel centres.

Determinism: everything follows from the seed through independent generators
``default_rng(SeedSequence(seed, spawn_key=(stream, frame)))``, so a frame's
noise, miscalibration and transient bar do not depend on how many frames precede
it (the rig's poses and which frames get a transient do depend on the count).
The same seed and preset give byte-identical files.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..poses.cameras import Intrinsics
from ..poses.lens import ThinLens
from ..rawio import RawnerfError, atomic_directory, atomic_output, write_dng, write_exr
from .camera import (
    Exposure,
    as_shot_neutral,
    binned_from_mosaic,
    camera_chromaticities,
    camera_from_rec709_matrix,
    digitise,
    exposure_scale,
    focal_length_mm,
    frame_metadata,
    mosaic_from_radiance,
    noise_profile,
    raw_image_from_dn,
    relative_exposure,
)
from .files import CaptureFiles, capture_files
from .geometry import PinholeCamera, binned_camera, camera_from_fov
from .presets import Preset, check_preset
from .preview import preview_from_dn, write_jpeg
from .render import GeometryImages, render_geometry, render_sensor_radiance
from .rigs import held_out_poses, train_poses
from .scenes import FIRST_TRANSIENT_ID, Scene, SceneObject, make_scene, transient_bar, transient_patch, with_objects

_F32 = np.float32
FORMAT_VERSION = 1
CONVENTION = (
    "OpenGL camera-to-world (4x4): the camera looks down its -z axis, +x right, +y up; world metres, +y up. "
    "Pixel (row v, column u) has its centre at (u + 0.5, v + 0.5); the ray through image point (x, y) "
    "is ((x - cx) / fx, -(y - cy) / fy, -1) in camera axes."
)

# Independent random streams (SeedSequence spawn keys).
_STREAM_NOISE, _STREAM_MISCALIBRATION, _STREAM_TRANSIENT, _STREAM_RIG, _STREAM_TRANSIENT_FRAMES = range(5)


def stream_rng(seed: int, stream: int, index: int) -> np.random.Generator:
    """The generator of one stream (noise, miscalibration, ...) for one frame."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, index)))


@dataclasses.dataclass(frozen=True, eq=False)
class FramePlan:
    """One view to simulate: its camera (mosaic resolution), exposure and transient."""

    name: str  # IMG_0000 (train) or TEST_0000 (held out)
    index: int  # position among its split
    held_out: bool
    camera: PinholeCamera
    exposure: Exposure
    transient: SceneObject | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class CapturePlan:
    """Everything a capture will contain, decided before any pixel is rendered."""

    preset: Preset
    seed: int
    scene: Scene
    frames: tuple[FramePlan, ...]
    test_frames: tuple[FramePlan, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class FrameImages:
    """The simulated data of one view (binned images at half the mosaic size)."""

    dn: np.ndarray | None  # (H, W) uint16 raw DN of the active area; None for held-out views
    camera_rgb: np.ndarray  # (H/2, W/2, 3) float32 clean binned camera RGB (normalised, unclipped)
    camera_rgb_clipped: np.ndarray  # (H/2, W/2, 3) float32 the same with every site clipped at white first
    rec709: np.ndarray  # (H/2, W/2, 3) float32 linear Rec.709 radiance x nominal exposure scale
    geometry: GeometryImages  # at the binned camera
    saturated_fraction: float  # of mosaic sites whose clean signal reaches white
    mean_signal: float  # mean clean signal of the mosaic, clipped at white


@dataclasses.dataclass(frozen=True)
class CaptureSummary:
    """What :func:`make_capture` wrote."""

    out_dir: Path
    frames: int
    test_frames: int
    files: int
    manifest: Path


def _miscalibration(preset: Preset, seed: int, index: int) -> tuple[float, float, float]:
    if preset.miscalibration == 0 or index == 0:
        return (1.0, 1.0, 1.0)  # frame 0 is the exact reference
    a = preset.miscalibration
    k = stream_rng(seed, _STREAM_MISCALIBRATION, index).uniform(1 - a, 1 + a, 3)
    return (float(k[0]), float(k[1]), float(k[2]))


def plan_capture(preset: Preset, seed: int, scene: Scene | None = None) -> CapturePlan:
    """Poses, exposures, miscalibrations and transients of every view (no rendering yet).

    Args:
        scene: the preset's scene if already built (``make_scene(preset.scene)``; it
            takes a second or two), to share it between captures.
    """
    check_preset(preset)
    if seed < 0:
        raise RawnerfError(None, f"seed must be >= 0, got {seed}")
    if scene is None:
        scene = make_scene(preset.scene)
    elif scene.name != preset.scene:
        raise RawnerfError(None, f"scene {scene.name!r} given for preset {preset.name!r}, which uses {preset.scene!r}")
    rig = scene.rig
    poses = train_poses(rig, preset.views, stream_rng(seed, _STREAM_RIG, 0))
    picks = stream_rng(seed, _STREAM_TRANSIENT_FRAMES, 0).choice(preset.views, size=preset.transients, replace=False)
    transient_frames = {int(i): FIRST_TRANSIENT_ID + j for j, i in enumerate(sorted(picks))}
    glow = 2.0 * float(np.mean(scene.ambient))
    frames = []
    for i, pose in enumerate(poses):
        stops = preset.bracket_stops[i % len(preset.bracket_stops)]
        exposure = Exposure(
            shutter_s=float(preset.shutter_s * 2.0**stops),
            iso=float(preset.iso),
            f_number=float(preset.f_number),
            miscalibration=_miscalibration(preset, seed, i),
        )
        camera = camera_from_fov(preset.width, preset.height, rig.hfov_deg, pose)
        transient = None
        if i in transient_frames:
            make = transient_bar if preset.transient_share == 0 else functools.partial(transient_patch, share=preset.transient_share)
            transient = make(stream_rng(seed, _STREAM_TRANSIENT, i), pose, rig.hfov_deg, preset.height / preset.width,
                             transient_frames[i], glow)  # fmt: skip
        frames.append(FramePlan(f"IMG_{i:04d}", i, False, camera, exposure, transient))
    reference = reference_exposure(preset)
    tests = [
        FramePlan(f"TEST_{i:04d}", i, True, camera_from_fov(preset.width, preset.height, rig.hfov_deg, pose), reference)
        for i, pose in enumerate(held_out_poses(rig, preset.test_views, preset.views))
    ]
    return CapturePlan(preset, int(seed), scene, tuple(frames), tuple(tests))


def _box_mean(image: np.ndarray) -> np.ndarray:
    """(H, W, C) -> (H/2, W/2, C) mean of each 2x2 block."""
    return _F32(0.25) * (image[0::2, 0::2] + image[1::2, 0::2] + image[0::2, 1::2] + image[1::2, 1::2])


def simulate_frame(plan: CapturePlan, frame: FramePlan) -> FrameImages:
    """Renders one view and, for a train view, exposes and digitises its raw mosaic."""
    sensor = plan.preset.sensor
    scene = with_objects(plan.scene, [frame.transient] if frame.transient is not None else [])
    radiance = render_sensor_radiance(scene, frame.camera, plan.preset.site_samples, plan.preset.psf_sigma)
    scale = exposure_scale(sensor, frame.exposure)
    signal = mosaic_from_radiance(radiance, sensor, scale * np.asarray(frame.exposure.miscalibration))
    dn = None
    if not frame.held_out:
        dn = digitise(signal, sensor, frame.exposure.iso, stream_rng(plan.seed, _STREAM_NOISE, frame.index))
    return FrameImages(
        dn=dn,
        camera_rgb=binned_from_mosaic(signal, sensor.cfa_pattern),
        camera_rgb_clipped=binned_from_mosaic(np.minimum(signal, _F32(1.0)), sensor.cfa_pattern),
        rec709=_box_mean(radiance) * _F32(scale),
        geometry=render_geometry(scene, binned_camera(frame.camera)),
        saturated_fraction=float(np.mean(signal >= 1)),
        mean_signal=float(np.mean(np.minimum(signal, 1))),
    )


def _write_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    with atomic_output(path) as tmp:
        Image.fromarray(image).save(tmp, format="PNG")


def _write_frame(root: Path, plan: CapturePlan, frame: FramePlan) -> dict[str, Any]:
    """Simulates one view, writes its files under ``root`` and returns its manifest entry."""
    images = simulate_frame(plan, frame)
    sensor = plan.preset.sensor
    exp = frame.exposure
    files = capture_files(root)
    truth = files.view(frame.name, "test" if frame.held_out else "train")
    written: dict[str, str] = {}  # kind -> file relative to the capture, for capture.json
    if images.dn is not None:
        meta = frame_metadata(sensor, exp, focal_length_mm(sensor, frame.camera.fx, frame.camera.width),
                              (frame.camera.width, frame.camera.height))
        written["raw"] = files.relative(files.raw(frame.name))
        write_dng(files.raw(frame.name), raw_image_from_dn(images.dn, sensor, meta), margins=sensor.margins)
        if plan.preset.jpeg:
            written["jpg"] = files.relative(files.jpeg(frame.name))
            write_jpeg(files.jpeg(frame.name), preview_from_dn(images.dn, sensor, exp.iso))
    # An empty DateTime keeps OpenImageIO from stamping the wall-clock time: same seed, same bytes.
    common = {
        "DateTime": "",
        "ExposureTime": float(exp.shutter_s),
        "FNumber": float(exp.f_number),
        "rawnerf:iso": float(exp.iso),
    }
    for key, image, what in (
        ("camera_rgb", images.camera_rgb, "binned raw expectation"),
        ("camera_rgb_clipped", images.camera_rgb_clipped, "sites clipped at white, binned raw expectation"),
    ):
        written[key] = files.relative(truth.file(key))
        write_exr(
            truth.file(key),
            image,
            pixel_type="float",
            chromaticities=camera_chromaticities(sensor),
            attributes={
                **common,
                "rawnerf:space": f"camera RGB, normalised 0 black 1 white ({what})",
                "rawnerf:miscalibration": list(exp.miscalibration),
            },
        )
    written["rec709"] = files.relative(truth.rec709)
    write_exr(
        truth.rec709,
        images.rec709,
        pixel_type="float",
        attributes={**common, "rawnerf:space": "scene-linear Rec.709 x nominal exposure scale"},
    )
    geo = images.geometry
    for key, depth, what in (("depth_z", geo.z, "z depth along -z, m"), ("depth_ray", geo.distance, "ray distance, m")):
        written[key] = files.relative(truth.file(key))
        write_exr(
            truth.file(key),
            depth[..., None],
            pixel_type="float",
            attributes={"DateTime": "", "rawnerf:quantity": what},
        )
    written["object_ids"] = files.relative(truth.object_ids)
    _write_png(truth.object_ids, geo.object_id)
    if frame.transient is not None:
        written["transient_mask"] = files.relative(truth.transient_mask)
        mask = geo.object_id == frame.transient.object_id
        _write_png(truth.transient_mask, np.where(mask, 255, 0).astype(np.uint8))
    return {
        "name": frame.name,
        "split": "test" if frame.held_out else "train",
        "files": written,
        "shutter_s": exp.shutter_s,
        "iso": exp.iso,
        "f_number": exp.f_number,
        "relative_exposure": relative_exposure(exp),
        "exposure_scale": exposure_scale(sensor, exp),
        "miscalibration": list(exp.miscalibration),
        "noise_profile": [list(p) for p in noise_profile(sensor, exp.iso)],
        "transient_id": None if frame.transient is None else frame.transient.object_id,
        "transient_pixels": 0
        if frame.transient is None
        else int(np.count_nonzero(geo.object_id == frame.transient.object_id)),
        "mean_signal": images.mean_signal,
        "saturated_fraction": images.saturated_fraction,
    }


def _cameras_json(plan: CapturePlan, files: CaptureFiles) -> dict[str, Any]:
    first = (plan.frames + plan.test_frames)[0].camera

    def entry(f: FramePlan) -> dict[str, Any]:
        return {
            "name": f.name,
            "split": "test" if f.held_out else "train",
            "raw": None if f.held_out else files.relative(files.raw(f.name)),
            "camera_to_world": f.camera.world_from_cam.tolist(),
        }

    return {
        "convention": CONVENTION,
        "mosaic": first.intrinsics(),
        "binned": binned_camera(first).intrinsics(),
        "note": "read_raw() returns the active area at 'mosaic' size (margins cropped); bin_bayer() and every "
        "ground-truth image are at 'binned' (half) size, whose intrinsics are exactly half",
        "frames": [entry(f) for f in plan.frames],
        "test_frames": [entry(f) for f in plan.test_frames],
    }


def _manifest(plan: CapturePlan, entries: Sequence[dict[str, Any]], tests: Sequence[dict[str, Any]]) -> dict[str, Any]:
    p = plan.preset
    sensor = p.sensor
    objects = [{"id": o.object_id, "name": o.name, "transient": False} for o in plan.scene.objects]
    objects += [
        {"id": f.transient.object_id, "name": f.transient.name, "transient": True, "frame": f.name}
        for f in plan.frames
        if f.transient is not None
    ]
    return {
        "format": "rawnerf-synth capture",
        "version": FORMAT_VERSION,
        "preset": p.name,
        "description": p.description,
        "scene": plan.scene.name,
        "scene_description": plan.scene.description,
        "seed": plan.seed,
        "settings": dataclasses.asdict(p),
        "mosaic_size": [p.width, p.height],
        "binned_size": [p.width // 2, p.height // 2],
        "colour": {
            "radiance_space": "scene-linear Rec.709, D65 white",
            "color_matrix_1": [list(r) for r in sensor.color_matrix],
            "calibration_illuminant_1": 21,
            "camera_from_rec709": camera_from_rec709_matrix(sensor).tolist(),
            "as_shot_neutral": as_shot_neutral(sensor).tolist(),
        },
        "objects": objects,
        "frames": list(entries),
        "test_frames": list(tests),
        "reference_frame": plan.frames[0].name,
        "notes": "A pipeline under test should read only raw/ (and jpg/); capture.json and ground_truth/ hold the "
        "answers (true miscalibration, transients, poses). See rawnerf.synth.capture for every file.",
    }


_NUMBER_LIST = re.compile(r"\[\s+((?:-?[\d.e+-]+|null|true|false)(?:,\s+(?:-?[\d.e+-]+|null|true|false))*)\s+\]")


def _dump_json(path: Path, data: Any) -> None:
    """Indented JSON with each innermost list of numbers on one line (matrix rows stay readable)."""
    text = _NUMBER_LIST.sub(
        lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", json.dumps(data, indent=1)
    )
    with atomic_output(path) as tmp:
        tmp.write_text(text + "\n")


def make_capture(
    out_dir: str | os.PathLike[str],
    preset: Preset,
    seed: int = 0,
    *,
    overwrite: bool = False,
    threads: int | None = None,
    scene: Scene | None = None,
) -> CaptureSummary:
    """Simulates and writes the capture ``preset`` with ``seed`` to ``out_dir`` (see the module docstring).

    Args:
        out_dir: a directory that does not exist or is empty; with ``overwrite`` an
            existing one is replaced, once the new capture is complete.
        threads: views simulated in parallel (default: the CPU count, at most 4).
        scene: the preset's scene, already built (see :func:`plan_capture`).

    Raises:
        RawnerfError: an invalid preset, or ``out_dir`` is in the way.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RawnerfError(out, "exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise RawnerfError(out, "exists and is not empty; choose another directory or pass --overwrite to replace it")
    plan = plan_capture(preset, seed, scene)
    views = plan.frames + plan.test_frames
    threads = threads or min(os.cpu_count() or 1, 4)
    with atomic_directory(out, overwrite=overwrite) as root:
        files = capture_files(root)
        folders = (files.raw_folder, files.truth_folder("train"), files.truth_folder("test"))
        for folder in folders + ((files.jpeg_folder,) if preset.jpeg else ()):
            folder.mkdir(parents=True, exist_ok=True)
        if threads == 1:
            entries = [_write_frame(root, plan, f) for f in views]
        else:
            with ThreadPoolExecutor(threads) as pool:
                entries = list(pool.map(lambda f: _write_frame(root, plan, f), views))
        train, tests = entries[: len(plan.frames)], entries[len(plan.frames) :]
        _dump_json(files.cameras, _cameras_json(plan, files))
        _dump_json(
            files.miscalibration,
            {
                "meaning": "true multiplier of each train frame's exposure per channel (R, G, B); the DNGs carry "
                "only the nominal exposure",
                "reference_frame": plan.frames[0].name,
                "frames": {e["name"]: e["miscalibration"] for e in train},
            },
        )
        _dump_json(files.manifest, _manifest(plan, train, tests))
        count = sum(len(fs) for _, _, fs in os.walk(root))
    return CaptureSummary(out, len(plan.frames), len(plan.test_frames), count, capture_files(out).manifest)


def reference_exposure(preset: Preset) -> Exposure:
    """The exposure every test view is rendered at: the preset's base shutter, ISO and aperture, exact."""
    return Exposure(float(preset.shutter_s), float(preset.iso), float(preset.f_number))


def defocus_truth(plan: CapturePlan, frame: FramePlan, lens: ThinLens) -> np.ndarray:
    """(H/2, W/2, 3) float32 clean binned camera RGB of ``frame``'s camera through ``lens`` (metres).

    The static scene (the frame's transient left out) at the reference exposure, no
    miscalibration, unclipped; each site integrates its footprint and lens PSF as the
    capture's own frames do (:func:`~rawnerf.synth.render.render_sensor_radiance`).
    """
    p = plan.preset
    radiance = render_sensor_radiance(plan.scene, frame.camera, p.site_samples, p.psf_sigma, lens=lens)
    scale = exposure_scale(p.sensor, reference_exposure(p))
    return binned_from_mosaic(mosaic_from_radiance(radiance, p.sensor, (scale, scale, scale)), p.sensor.cfa_pattern)


def defocus_truth_path(capture_dir: str | os.PathLike[str], frame: FramePlan) -> Path:
    """``ground_truth/{train,test}/NAME_defocus.exr`` of a view."""
    view = capture_files(capture_dir).view(frame.name, "test" if frame.held_out else "train")
    return view.folder / f"{frame.name}_defocus.exr"


def write_defocus_truth(
    capture_dir: str | os.PathLike[str], plan: CapturePlan, lens: ThinLens, frames: Sequence[FramePlan]
) -> list[Path]:
    """Writes :func:`defocus_truth` of each of ``frames`` into the capture (atomically, one file a view).

    ``plan`` is the capture's own (:func:`plan_capture` of its preset and seed); the lens
    (focus distance, radius in metres, samples) is recorded in each file's header.
    """
    root = Path(capture_dir)
    if not capture_files(root).manifest.is_file():
        raise RawnerfError(root, "is not a rawnerf-synth capture (no capture.json)")
    written = []
    for frame in frames:
        path = defocus_truth_path(root, frame)
        write_exr(path, defocus_truth(plan, frame, lens), pixel_type="float",
                  chromaticities=camera_chromaticities(plan.preset.sensor),
                  attributes={"DateTime": "", "rawnerf:space": "camera RGB, normalised 0 black 1 white (binned raw "
                              "expectation through a thin lens; reference exposure, static scene)",
                              "rawnerf:focus_distance_m": float(lens.focus_distance),
                              "rawnerf:aperture_radius_m": float(lens.aperture_radius),
                              "rawnerf:lens_samples": int(lens.samples)})  # fmt: skip
        written.append(path)
    return written


@dataclasses.dataclass(frozen=True, eq=False)
class TrueView:
    """One view of ``ground_truth/cameras.json``: ``world_from_cam`` (4, 4) float64 OpenGL, metres."""

    name: str
    split: str  # "train" (a raw frame) or "test" (a held-out view)
    world_from_cam: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class TrueCameras:
    """A capture's exact cameras (``ground_truth/cameras.json``): intrinsics at both sizes, every pose."""

    mosaic: Intrinsics  # of the raw active area (read_raw)
    binned: Intrinsics  # of bin_bayer and every ground-truth image: exactly half
    frames: tuple[TrueView, ...]  # the train frames, in raw/ order
    test_frames: tuple[TrueView, ...]


def read_true_cameras(capture_dir: str | os.PathLike[str]) -> TrueCameras:
    """Reads ``ground_truth/cameras.json`` of a capture made by :func:`make_capture`.

    Raises:
        RawnerfError: no readable cameras.json (not a synthetic capture).
    """
    path = capture_files(capture_dir).cameras
    try:
        cams = json.loads(path.read_text())
    except FileNotFoundError:
        raise RawnerfError(capture_dir, "not a synthetic capture (no ground_truth/cameras.json)") from None
    except (OSError, ValueError) as exc:
        raise RawnerfError(path, f"unreadable cameras file ({exc})") from None

    def intrinsics(d: dict[str, Any]) -> Intrinsics:
        return Intrinsics(fx=d["fx"], fy=d["fy"], cx=d["cx"], cy=d["cy"], width=d["width"], height=d["height"])

    def views(entries: list[dict[str, Any]]) -> tuple[TrueView, ...]:
        return tuple(TrueView(e["name"], e["split"], np.asarray(e["camera_to_world"], dtype=np.float64)) for e in entries)

    return TrueCameras(intrinsics(cams["mosaic"]), intrinsics(cams["binned"]), views(cams["frames"]), views(cams["test_frames"]))


def write_true_poses(capture_dir: str | os.PathLike[str]) -> Path:
    """Writes the capture's true poses, binned intrinsics and depth bounds as ``transforms.json``.

    For benchmarks and tests that must not be confounded by SfM error: ingest then
    imports these poses (``poses="auto"`` finds the file). Near/far per frame are the
    0.1 and 99.9 percentiles of the true z depth, as sparse points would give.
    """
    from ..poses.cameras import CameraPoses
    from ..poses.formats import write_transforms_json
    from ..rawio import read_exr

    files = capture_files(capture_dir)
    cams = read_true_cameras(capture_dir)
    frames = cams.frames
    bounds = np.array([np.percentile(read_exr(files.view(f.name).depth_z)[0], [0.1, 99.9]) for f in frames])
    poses = CameraPoses(
        tuple(files.relative(files.raw(f.name)) for f in frames),
        np.stack([f.world_from_cam for f in frames]),
        (cams.binned,) * len(frames),
        bounds=bounds,
    )
    write_transforms_json(files.true_poses, poses)
    return files.true_poses


def object_mask(capture_dir: str | os.PathLike[str], view: str, objects: Sequence[str]) -> np.ndarray:
    """(H/2, W/2) bool: where view ``view`` (a train frame ``IMG_0003`` or a test view ``TEST_0000``) sees ``objects``.

    From the view's ``*_object_ids.png`` and the names in ``capture.json``
    "objects"; the exact truth for mask IoU, at the binned resolution.

    Raises:
        RawnerfError: no capture.json, an unknown view, or unknown object names
            (the known ones are listed).
    """
    root = Path(capture_dir)
    described = _read_capture_manifest(root)
    ids = _object_ids(capture_files(root).manifest, described, objects)
    entries = {e["name"]: e for e in described.get("frames", []) + described.get("test_frames", [])}
    if view not in entries:
        raise RawnerfError(capture_files(root).manifest, f"no view {view!r} (views are {', '.join(sorted(entries)[:4])}, ...)")
    return _view_mask(root, entries[view], ids)


def check_object_names(names: Sequence[str], known: Sequence[str], source: Any, option: str) -> None:
    """Refuses an empty list or names not in ``known`` (``option``: the CLI flag, for the message)."""
    prefix = f"{option}: " if option else ""
    if not names:
        raise RawnerfError(source, f"{prefix}no object named for the mask; choose from {', '.join(known)}")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise RawnerfError(source, f"{prefix}unknown object {', '.join(map(repr, unknown))}; the capture's objects are {', '.join(known)}")


def write_object_masks(
    capture_dir: str | os.PathLike[str],
    objects: Sequence[str],
    out_dir: str | os.PathLike[str] | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Writes one 8-bit mask PNG per train frame, 255 where ``objects`` are seen, 0 elsewhere; returns the folder.

    The masks are named like the raws (``IMG_0003.png`` for ``raw/IMG_0003.dng``),
    at the binned resolution, ready for ``rawnerf-ingest --masks``. ``out_dir``
    defaults to ``CAPTURE/masks``; it is written under a temporary name and renamed.

    Raises:
        RawnerfError: unknown object names (the known ones are listed), or
            ``out_dir`` exists and is not empty without ``overwrite``.
    """
    root = Path(capture_dir)
    described = _read_capture_manifest(root)
    ids = _object_ids(capture_files(root).manifest, described, objects)  # before anything is written
    out = capture_files(root).masks_folder if out_dir is None else Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise RawnerfError(out, "exists and is not empty; choose another folder or pass overwrite=True")
    with atomic_directory(out, overwrite=overwrite) as tmp:
        for entry in described["frames"]:
            mask = _view_mask(root, entry, ids)
            _write_png(tmp / f"{entry['name']}.png", np.where(mask, 255, 0).astype(np.uint8))
    return out


def _view_mask(root: Path, entry: dict[str, Any], ids: Sequence[int]) -> np.ndarray:
    """(H/2, W/2) bool: where the view of a capture.json entry sees one of ``ids``."""
    from PIL import Image

    path = root / entry["files"]["object_ids"]
    try:
        with Image.open(path) as im:
            id_image = np.asarray(im)
    except (OSError, ValueError) as exc:
        raise RawnerfError(path, f"unreadable object-id image ({exc})") from None
    return np.isin(id_image, np.asarray(ids, dtype=id_image.dtype))


def _read_capture_manifest(root: Path) -> dict[str, Any]:
    path = capture_files(root).manifest
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RawnerfError(root, "not a synthetic capture (no capture.json); make one with rawnerf-synth") from None
    except (OSError, ValueError) as exc:
        raise RawnerfError(path, f"unreadable capture manifest ({exc})") from None


def _object_ids(source: Path, described: dict[str, Any], names: Sequence[str]) -> tuple[int, ...]:
    """The ids of the objects called ``names`` in a capture.json's "objects"."""
    by_name: dict[str, list[int]] = {}
    for o in described.get("objects", []):
        by_name.setdefault(o["name"], []).append(int(o["id"]))
    check_object_names(names, list(by_name), source, "")
    return tuple(i for n in names for i in by_name[n])
