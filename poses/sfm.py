"""Structure from motion with pycolmap: SIFT, matching, mapping, and a checked, explained result.

Pipeline (all on the CPU, no window, no download):

1. The given 8-bit images are linked (or copied) into ``work_dir/colmap/images``
   under index-prefixed names (``00012_<name>.png``), so COLMAP's name order, which
   its sequential matcher follows, is the caller's order.
2. SIFT extraction with one shared camera (``SfmConfig.camera_model``).
3. Matching: exhaustive for up to ``exhaustive_max_images`` images, else
   sequential with ``sequential_overlap`` neighbours and loop detection off (it
   would need a vocabulary tree file).
4. Incremental mapping. COLMAP may return several models, or none (an empty dict,
   no exception); the one with the most registered images is used and the choice
   is reported. A wrong reconstruction can still register every image: its mean
   reprojection error is the warning sign, so above ``max_reprojection_px`` (or
   with too few images registered) global mapping (GLOMAP) is tried as well and
   the better model kept.
5. Images that did not register are reported by name with a reason ("no
   features" for frames too dark or blank to detect anything, "not registered"
   otherwise) and left out; the run fails with a :class:`RawnerfError` only when
   fewer than the required minimum registered.

Everything is written under ``work_dir/colmap/`` (``images/``, ``database.db``,
``incremental/``, ``global/``, the chosen model in ``sparse/0``), and COLMAP's log
goes to ``work_dir/colmap/colmap.log.*`` instead of the terminal. That folder is
replaced on every run; nothing else in ``work_dir`` is touched, so the input
images may live there (but not inside ``colmap/``).

Result conventions: :attr:`SfmResult.poses` are in rawnerf's conventions (OpenGL
camera-to-world) but in SfM's own, arbitrary world frame and scale, *not*
normalised (see :func:`rawnerf.poses.conventions.normalize_scene`); intrinsics are
in pixels of the images given; names are the caller's names. Runs are not
bit-reproducible even with a fixed seed (COLMAP is multi-threaded).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from ..rawio import RawnerfError
from .cameras import CameraPoses
from .formats import poses_from_reconstruction

MapperName = Literal["incremental", "global"]
#: Fewer SIFT keypoints than this: the image is reported as featureless (dark, blank).
FEW_KEYPOINTS = 50
#: A registered image that sees fewer than this fraction of the median image's
#: points is reported as weakly posed (its pose rests on few points: check it).
WEAK_POINTS_FRACTION = 0.25


@dataclasses.dataclass(frozen=True)
class SfmConfig:
    """Options for :func:`solve_poses`."""

    camera_model: Literal["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL"] = "SIMPLE_PINHOLE"
    """Shared camera model. Pinhole models match how rays are cast later; use
    SIMPLE_RADIAL for lenses with visible distortion."""
    focal_length_factor: float = 1.2
    """Initial focal length as a multiple of the longer image side (proxies carry no EXIF)."""
    known_focal_factor: float | None = None
    """The focal length as a multiple of the longer image side, when the capture's metadata
    says it (:func:`rawnerf.poses.cameras.focal_from_metadata`): it is then held fixed.
    A forward-facing rig constrains the focal length weakly: a free one came out 7 %
    and 17 % long on two ingests of the demo capture (26 % short from raw proxies),
    the rotations bending to match (0.6-0.9 degrees median error; 0.3 held at the
    true focal length, 0.34-0.44 held 3 % off)."""
    max_image_size: int = 1600
    """SIFT runs on images downscaled to this longest side (poses stay in full pixels)."""
    max_num_features: int = 8192
    matcher: Literal["auto", "exhaustive", "sequential"] = "auto"
    exhaustive_max_images: int = 60
    """With matcher "auto": exhaustive matching up to this many images, sequential above."""
    sequential_overlap: int = 10
    """Sequential matching: each image is matched with this many following images."""
    min_registered: int = 3
    """Fail unless at least this many images register..."""
    min_registered_fraction: float = 0.5
    """... and at least this fraction of all images."""
    max_reprojection_px: float = 0.5
    """Mean reprojection error above which a model is suspect and global mapping is tried too.
    Good models of real photos at ~1000-1600 px typically reproject to 0.3-0.8 px, clean
    renders to ~0.15 px; a wrong model shows about twice its capture's typical error."""
    seed: int = 0
    num_threads: int = -1
    """-1: all cores."""


@dataclasses.dataclass(frozen=True, eq=False)
class SfmResult:
    """What :func:`solve_poses` found.

    Fields:
        poses: the registered images (caller's names and order), OpenGL
            camera-to-world, SfM world frame, not normalised; with sparse points and
            per-image bounds.
        registered: names of the posed images, in the caller's order.
        dropped: name -> why it is missing ("no features (2 keypoints)", "not registered").
        mapper: which mapper produced the model used.
        model_sizes: registered-image counts of every model the mapper(s) returned.
        mean_reprojection_px: the model's mean reprojection error, pixels.
        points_per_image: name -> number of the model's 3D points the image observes.
        weakly_posed: registered images seeing under a quarter of the median
            image's points: posed, kept, but worth checking (also in ``notes``).
        timings_s: seconds per stage (extract, match, incremental, global).
        model_dir: the chosen model, written as a COLMAP sparse folder.
        log_path: COLMAP's log file (or None if it wrote none).
        notes: one line per decision taken (model choice, fallbacks), for a person.
    """

    poses: CameraPoses
    registered: tuple[str, ...]
    dropped: Mapping[str, str]
    mapper: MapperName
    model_sizes: tuple[int, ...]
    mean_reprojection_px: float
    points_per_image: Mapping[str, int]
    weakly_posed: tuple[str, ...]
    timings_s: Mapping[str, float]
    model_dir: Path
    log_path: Path | None
    notes: tuple[str, ...]

    def report(self) -> str:
        """A short human-readable account: counts, the model used, dropped images, decisions."""
        total = len(self.registered) + len(self.dropped)
        lines = [
            f"SfM posed {len(self.registered)} of {total} images with {self.mapper} mapping "
            f"(mean reprojection error {self.mean_reprojection_px:.3f} px)",
            *self.notes,
        ]
        lines += [f"  dropped {name}: {why}" for name, why in self.dropped.items()]
        return "\n".join(lines)


@contextlib.contextmanager
def _colmap_log_to(folder: Path) -> Iterator[None]:
    """Routes COLMAP's (glog) messages to a file in ``folder`` for the duration; restores the terminal."""
    import pycolmap

    log = pycolmap.logging
    saved = (log.alsologtostderr, log.stderrthreshold)
    log.alsologtostderr = False
    log.stderrthreshold = 3  # FATAL only: errors are reported by us, in words
    log.set_log_destination(log.Level.INFO, str(folder / "colmap.log."))
    try:
        yield
    finally:
        log.set_log_destination(log.Level.INFO, "")
        log.alsologtostderr, log.stderrthreshold = saved


def _fresh_folder(root: Path, images: Sequence[tuple[str, Path]]) -> None:
    """Empties ``root`` for a new run, refusing if an input image lives inside it."""
    for name, path in images:
        # A link inside the folder dies with it even when its target lives elsewhere.
        inside = Path(path).absolute().is_relative_to(root.absolute())
        if inside or Path(path).resolve().is_relative_to(root.resolve()):
            raise RawnerfError(path, f"SfM input {name!r} lies inside the SfM work folder {root}, which is replaced")
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)


def _stage_images(images: Sequence[tuple[str, Path]], image_dir: Path) -> dict[str, str]:
    """Links each image into ``image_dir`` under an index-prefixed name; returns COLMAP name -> caller name."""
    image_dir.mkdir(parents=True)
    width = max(5, len(str(len(images))))
    name_of = {}
    for k, (name, path) in enumerate(images):
        path = Path(path)
        if not path.is_file():
            raise RawnerfError(path, f"SfM image for {name!r} does not exist")
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
        colmap_name = f"{k:0{width}d}_{safe}{path.suffix.lower()}"
        target = image_dir / colmap_name
        try:
            os.symlink(path.resolve(), target)
        except OSError:
            shutil.copyfile(path, target)  # no symlinks on this file system
        name_of[colmap_name] = name
    return name_of


@dataclasses.dataclass(frozen=True, eq=False)
class _Model:
    """One reconstruction and what decides between models."""

    mapper: MapperName
    reconstruction: Any  # pycolmap.Reconstruction
    size: int  # registered images
    error: float  # mean reprojection error, px


def _models_from(mapper: MapperName, reconstructions: Mapping[int, Any]) -> list[_Model]:
    """The non-empty models a mapper returned, largest first (then lowest error)."""
    models = [
        _Model(mapper, r, r.num_reg_images(), r.compute_mean_reprojection_error()) for r in reconstructions.values()
    ]
    return sorted((m for m in models if m.size > 0), key=lambda m: (-m.size, m.error))


def _pick(candidates: Sequence[_Model], max_error: float) -> _Model:
    """The model to keep.

    Among the models within 90 % of the largest: trusted ones (error under the
    limit) first, then the most images, then the lowest error. A trusted model that
    lost many images does not beat a suspect one that kept them.
    """
    largest = max(m.size for m in candidates)
    close = [m for m in candidates if m.size >= 0.9 * largest]
    return min(close, key=lambda m: (m.error > max_error, -m.size, m.error))


def solve_poses(images: Sequence[tuple[str, Path]], work_dir: str | os.PathLike[str], config: SfmConfig) -> SfmResult:
    """Poses ``images`` by SfM (module docstring for the steps and the result's conventions).

    Args:
        images: (name, path) pairs: a unique name per image and an 8-bit PNG/JPEG
            COLMAP can read (camera JPEGs or proxies from :mod:`rawnerf.poses.proxies`).
        work_dir: a folder; its ``colmap/`` sub-folder (replaced on every run,
            kept afterwards for inspection) receives the database, the staged
            images, the models and the log.
        config: the options.

    Raises:
        RawnerfError: no model at all, or fewer images registered than required;
            the message lists what registered and what to try.
    """
    import pycolmap

    root = Path(work_dir) / "colmap"
    names = [name for name, _ in images]
    if len(set(names)) != len(names):
        raise RawnerfError(None, "SfM image names must be unique")
    required = max(config.min_registered, math.ceil(config.min_registered_fraction * len(images)))
    if len(images) < max(required, 2):
        raise RawnerfError(None, f"SfM needs at least {max(required, 2)} images, got {len(images)}")
    _fresh_folder(root, images)
    image_dir = root / "images"
    name_of = _stage_images(images, image_dir)
    database = root / "database.db"
    timings: dict[str, float] = {}
    notes: list[str] = []
    pycolmap.set_random_seed(config.seed)
    with _colmap_log_to(root):
        timings["extract"] = _extract_features(database, image_dir, config)
        keypoints = _keypoint_counts(database, name_of)
        matcher, timings["match"] = _match_features(database, len(images), config)
        notes.append(f"{matcher} matching of {len(images)} images")
        candidates, model_sizes = _map(database, image_dir, root, config, required, notes, timings)
    if not candidates:
        raise RawnerfError(root, _failure_message(names, keypoints, [], required))
    chosen = _pick(candidates, config.max_reprojection_px)
    if len(candidates) > 1:
        notes.append(f"kept the {chosen.mapper} model")
    model = chosen.reconstruction
    colmap_registered = {img.name for img in model.images.values() if img.has_pose}
    registered = tuple(name_of[n] for n in sorted(name_of) if n in colmap_registered)
    if chosen.size < required:
        raise RawnerfError(root, _failure_message(names, keypoints, registered, required))
    dropped = {
        name_of[n]: _why_dropped(keypoints.get(n)) for n in sorted(name_of) if n not in colmap_registered
    }
    seen = {name_of[img.name]: int(img.num_points3D) for img in model.images.values() if img.name in colmap_registered}
    points_per_image = {name: seen[name] for name in registered}
    weak, weak_note = _weak_images(points_per_image)
    notes += weak_note
    model_dir = root / "sparse" / "0"
    model_dir.mkdir(parents=True)
    model.write(model_dir)
    logs = sorted(root.glob("colmap.log.*"))
    return SfmResult(
        poses=poses_from_reconstruction(model, name_of).subset(registered),
        registered=registered,
        dropped=dropped,
        mapper=chosen.mapper,
        model_sizes=tuple(model_sizes),
        mean_reprojection_px=float(chosen.error),
        points_per_image=points_per_image,
        weakly_posed=weak,
        timings_s=timings,
        model_dir=model_dir,
        log_path=logs[-1] if logs else None,
        notes=tuple(notes),
    )


def _extract_features(database: Path, image_dir: Path, config: SfmConfig) -> float:
    """SIFT features of every image into ``database``, one shared camera; returns the seconds taken."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = config.camera_model
    reader.default_focal_length_factor = config.focal_length_factor
    if config.known_focal_factor is not None:
        reader.camera_params = _camera_params(config.camera_model, config.known_focal_factor, image_dir)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = config.max_image_size
    extraction.num_threads = config.num_threads
    extraction.sift.max_num_features = config.max_num_features
    t0 = time.perf_counter()
    pycolmap.extract_features(
        database,
        image_dir,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    return time.perf_counter() - t0


def _camera_params(model: str, focal_factor: float, image_dir: Path) -> str:
    """COLMAP's ``camera_params`` for ``model``: focal length ``focal_factor`` x the longer
    side of the (shared-size) images, principal point at their centre."""
    from PIL import Image

    with Image.open(min(image_dir.iterdir())) as im:
        w, h = im.size
    f, cx, cy = focal_factor * max(w, h), w / 2.0, h / 2.0
    params = {"SIMPLE_PINHOLE": (f, cx, cy), "PINHOLE": (f, f, cx, cy), "SIMPLE_RADIAL": (f, cx, cy, 0.0)}
    return ",".join(f"{v:.8g}" for v in params[model])


def _match_features(database: Path, count: int, config: SfmConfig) -> tuple[str, float]:
    """Matches and verifies image pairs in ``database``; returns the matcher used and the seconds taken."""
    import pycolmap

    matcher = config.matcher
    if matcher == "auto":
        matcher = "exhaustive" if count <= config.exhaustive_max_images else "sequential"
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = config.num_threads
    t0 = time.perf_counter()
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = config.sequential_overlap
        pairing.loop_detection = False  # needs a vocabulary tree: a download
        pycolmap.match_sequential(
            database, matching_options=matching, pairing_options=pairing, device=pycolmap.Device.cpu
        )
    return matcher, time.perf_counter() - t0


def _map(
    database: Path,
    image_dir: Path,
    root: Path,
    config: SfmConfig,
    required: int,
    notes: list[str],
    timings: dict[str, float],
) -> tuple[list[_Model], list[int]]:
    """Incremental mapping, and global mapping when that result is missing, small or suspect.

    Returns the candidate models (the largest of each mapper) and the sizes of all
    models found; appends its decisions to ``notes`` and its times to ``timings``.
    """
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    options.min_model_size = 3  # small captures: keep every model, pick the largest below
    options.ba_refine_focal_length = config.known_focal_factor is None
    options.num_threads = config.num_threads
    options.random_seed = config.seed
    t0 = time.perf_counter()
    found = pycolmap.incremental_mapping(database, image_dir, root / "incremental", options)
    incremental = _models_from("incremental", found)
    timings["incremental"] = time.perf_counter() - t0
    sizes = [m.size for m in incremental]
    if len(incremental) > 1:
        listed = ", ".join(map(str, sizes))
        notes.append(f"incremental mapping made {len(incremental)} models of {listed} images; the largest is used")
    best = incremental[0] if incremental else None
    if best is None:
        why = "found no model"
    elif best.error > config.max_reprojection_px:
        why = f"mean reprojection error {best.error:.3f} px > {config.max_reprojection_px} px"
    elif best.size < required:
        why = f"registered only {best.size} images"
    else:
        return [best], sizes
    t0 = time.perf_counter()
    global_models = _global_models(database, image_dir, root, config)
    timings["global"] = time.perf_counter() - t0
    sizes += [m.size for m in global_models]
    outcome = f"{global_models[0].size} images, {global_models[0].error:.3f} px" if global_models else "no model"
    notes.append(f"incremental mapping {why}; tried global mapping: {outcome}")
    return incremental[:1] + global_models[:1], sizes


def _why_dropped(keypoints: int | None) -> str:
    if keypoints is None:
        return "COLMAP could not read the image"
    if keypoints < FEW_KEYPOINTS:
        return f"no features ({keypoints} keypoints): too dark, blurred or blank"
    return f"not registered ({keypoints} keypoints, too few verified matches)"


def _weak_images(points_per_image: Mapping[str, int]) -> tuple[tuple[str, ...], list[str]]:
    """Registered images that see far fewer points than the median image, and a note naming them."""
    counts = sorted(points_per_image.values())
    median = counts[len(counts) // 2]
    weak = tuple(n for n, c in points_per_image.items() if c < WEAK_POINTS_FRACTION * median)
    if not weak:
        return weak, []
    listed = ", ".join(f"{n} ({points_per_image[n]})" for n in weak)
    return weak, [f"weakly posed (fewer than {WEAK_POINTS_FRACTION:.0%} of the median {median} points): {listed}"]


def _keypoint_counts(database: Path, name_of: Mapping[str, str]) -> dict[str, int]:
    """COLMAP image name -> number of SIFT keypoints (images COLMAP could not read are absent)."""
    import pycolmap

    db = pycolmap.Database.open(database)
    try:
        images = [img for img in db.read_all_images() if img.name in name_of]
        return {img.name: db.num_keypoints_for_image(img.image_id) for img in images}
    finally:
        db.close()


def _global_models(database: Path, image_dir: Path, root: Path, config: SfmConfig) -> list[_Model]:
    """Global mapping's models, largest first; [] when this pycolmap has none or it fails."""
    import pycolmap

    if not hasattr(pycolmap, "global_mapping"):
        return []
    options = pycolmap.GlobalPipelineOptions()
    options.mapper.bundle_adjustment.refine_focal_length = config.known_focal_factor is None
    options.num_threads = config.num_threads
    options.random_seed = config.seed
    try:
        return _models_from("global", pycolmap.global_mapping(database, image_dir, root / "global", options))
    except RuntimeError:
        return []  # GLOMAP raises on a view graph it cannot use; incremental's answer stands


def _failure_message(
    names: Sequence[str], keypoints: Mapping[str, int], registered: Sequence[str], required: int
) -> str:
    """The RawnerfError text for a failed run: what registered, the feature counts, what to try."""
    counts = sorted(keypoints.values())
    featureless = sum(1 for c in counts if c < FEW_KEYPOINTS) + (len(names) - len(counts))
    lines = [
        f"SfM posed {len(registered)} of {len(names)} images, fewer than the {required} required",
    ]
    if registered:
        shown = ", ".join(list(registered)[:10]) + (" ..." if len(registered) > 10 else "")
        lines.append(f"registered: {shown}")
    if counts:
        lines.append(f"SIFT keypoints per image: min {counts[0]}, median {counts[len(counts) // 2]}, max {counts[-1]}")
    if featureless:
        lines.append(f"{featureless} images gave (almost) no features: too dark, blurred or blank")
    lines.append(
        "try: more overlap between shots, matcher='exhaustive', proxies developed from the raws "
        "(for dark captures), a lower minimum, or import known poses (sparse/0, poses_bounds.npy, transforms.json)"
    )
    return "; ".join(lines)
