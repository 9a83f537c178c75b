"""Ingest: a folder of raw files -> a posed, compact dataset (see :mod:`.format`).

Stages, each timed and reported:

1. **discover** the raws/EXRs, pose files and camera JPEGs (:mod:`.discover`);
2. **decode** every frame in parallel worker processes straight into memory-mapped
   float16 arrays, linting each (exposure, ISO, levels, pattern, problems) and
   writing an 8-bit SfM proxy when SfM will run (:mod:`.decode`);
3. **expose**: relative exposures and exposure groups (:mod:`.exposure`);
4. **pose**: import poses from a file or run SfM on the camera JPEGs or proxies,
   dropping (and reporting) frames that fail to register (:mod:`rawnerf.poses`);
5. **masks** (only with ``IngestConfig.masks``): one object mask per posed frame,
   read and reduced to the binned resolution (:func:`.decode.read_mask`);
6. **write** the split and ``transforms.json``;
7. **nerfstudio**: the 8-bit sRGB image (and mask) of every posed frame that
   ``transforms.json`` names, one develop shared by the scene (:mod:`.nerfstudio`);
   then the manifest, with these stage times.

Masks: a folder holding one image per frame, named by the frame's stem
(``IMG_0001.ARW`` -> ``IMG_0001.png``; ``.png``, ``.tif``/``.tiff`` or
``.jpg``/``.jpeg``, any case). Nonzero is the object (see :func:`.decode.read_mask`
for grey, RGB, alpha and JPEG). A mask is either at the binned resolution or, for
raws, at the raw active area, reduced by the 2x2 mean to the fraction of each
binned pixel that is the object. Ingest never rotates pixels (the raws are stored
in the sensor's orientation, whatever their EXIF orientation says), so masks must
be drawn on the stored pixels too. Every posed frame needs a mask; frames that are
dropped (unreadable) or left unposed need none, and theirs are not read. A capture
whose masks are all empty or all full is refused: a head trained on them learns a
constant, and that is almost always a wrong folder or a wrong rule (an object
out of view in some frames is fine).

Everything is written into a temporary directory beside the output, renamed into
place at the very end: an interrupted or failed ingest leaves no partial dataset,
and an existing dataset is replaced only with ``overwrite``.

Crash safety (``kill -9`` at any instant): an ingest holds an exclusive lock
(``flock`` on ``.NAME.lock`` beside the output) while it writes, so the next
ingest into the same output knows that the temporary directories of the same
name it finds (``.NAME.XXXXXXXX.tmp``, ``.NAME.old-PID``, named by
:func:`rawnerf.rawio.atomic_directory`) are an interrupted run's and removes
them; a dataset moved aside by an ``overwrite`` that was killed before its
replacement landed is moved back first. Decode workers exit when the ingest
process dies. Rerunning an interrupted ingest gives the same bytes as an
uninterrupted one (the manifest's ``timings`` aside).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from .. import __version__
from ..poses.cameras import focal_from_metadata
from ..rawio import Metadata, RawnerfError, atomic_directory, sha256_of
from .decode import (
    MASK_SUFFIXES,
    DecodedFrame,
    DecodeJob,
    decode_frame,
    probe_shape,
    read_mask,
)
from .discover import Capture, find_capture
from .exposure import ExposureSettings, plan_exposures
from .config import IngestConfig
from .format import MANIFEST, TRANSFORMS, write_manifest
from .manifest import (
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGES,
    MASKS,
    SATURATED,
    AsShotColour,
    DroppedImage,
    ExposureGroups,
    Frame,
    Manifest,
    MaskEntry,
)

@dataclasses.dataclass(frozen=True)
class IngestReport:
    """What an ingest did, for the summary."""

    dataset: Path
    frames: tuple[DecodedFrame, ...]  # every input, in order, with errors
    kept: int
    posed: int
    dropped: tuple[tuple[str, str], ...]  # (file name, reason)
    timings: dict[str, float]
    size_bytes: int
    pose_report: str
    recovered: tuple[str, ...] = ()  # leftovers of interrupted ingests cleared first
    masks: int = 0  # object masks stored (one per posed frame); 0 without IngestConfig.masks


Progress = Callable[[str, int, int], None]  # (stage, done, total)


def _no_progress(stage: str, done: int, total: int) -> None:
    del stage, done, total


def _decode_all(jobs: Sequence[DecodeJob], workers: int, progress: Progress) -> list[DecodedFrame]:
    results: list[DecodedFrame] = []
    if workers <= 1 or len(jobs) <= 1:
        for k, job in enumerate(jobs):
            results.append(decode_frame(job))
            progress("decode", k + 1, len(jobs))
        return results
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: the parent may hold threads (numpy, JAX) that fork would copy mid-state.
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(),))
    with pool:
        futures = [pool.submit(decode_frame, job) for job in jobs]
        for k, fut in enumerate(as_completed(futures)):
            results.append(fut.result())
            progress("decode", k + 1, len(jobs))
    return sorted(results, key=lambda r: r.index)


def _exit_with_parent(parent_pid: int) -> None:
    """Decode-worker initializer: the worker exits as soon as the ingest process is gone.

    A pool worker whose parent was killed (SIGKILL runs no cleanup) would otherwise
    wait on its task queue forever.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Holds an exclusive lock on writing ``out`` (``.NAME.lock`` beside it); removes the lock file after.

    The kernel drops an ``flock`` when its holder dies, however it dies, so a lock
    file left by a killed ingest does not block the next one.
    """
    import fcntl

    lock = out.with_name(f".{out.name}.lock")
    for _ in range(10):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RawnerfError(out, f"another ingest is writing it (it holds {lock.name}); wait for it to finish") from None
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the previous holder removed the file we locked: lock the new one
    else:
        raise RawnerfError(out, f"could not lock {lock.name}")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(fd)


def _clear_interrupted(out: Path) -> list[str]:
    """Removes what killed ingests into ``out`` left beside it (call with the lock held); returns what was done.

    A dataset moved aside by an ``overwrite`` killed between its two renames is
    complete (only the rename back is missing): it is moved back when ``out`` is
    missing.
    """
    name = re.escape(out.name)
    temporary = re.compile(rf"^\.{name}\.[a-z0-9_]{{8}}\.tmp$")  # mkdtemp's names
    moved_aside = re.compile(rf"^\.{name}\.old-\d+$")
    done: list[str] = []
    olds = sorted((p for p in out.parent.iterdir() if moved_aside.match(p.name) and p.is_dir()), key=lambda p: p.stat().st_mtime)
    if olds and not out.exists():
        os.replace(olds.pop(), out)
        done.append(f"restored {out.name} from an interrupted overwrite")
    for p in olds + [p for p in out.parent.iterdir() if temporary.match(p.name) and p.is_dir()]:
        shutil.rmtree(p, ignore_errors=True)
        done.append(f"removed {p.name} left by an interrupted ingest")
    return done


def _exposure_settings(frame: DecodedFrame) -> ExposureSettings:
    m = frame.metadata
    return ExposureSettings(shutter_s=float(m["exposure_time_s"]), iso=m.get("iso"), f_number=m.get("f_number"))


def _develop_transform(frame: DecodedFrame) -> AsShotColour | None:
    """The as-shot DNG colour transform of a frame (gains, matrix, white), or None if unknown.

    ``rec709_from_raw`` folds the white balance into the matrix: binned camera RGB
    -> linear Rec.709, the one matrix renders of the trained scene need.
    """
    from ..isp.colour_dng import as_shot_neutral, colour_transform_from_neutral

    meta = Metadata.from_json(frame.metadata)
    try:
        neutral = as_shot_neutral(meta, frame.source)
        if neutral is None:
            return None
        transform = colour_transform_from_neutral(meta, neutral, white_balance="as-shot", source=frame.source)
    except RawnerfError:
        return None
    return AsShotColour.of(transform)


def ingest(
    capture_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: IngestConfig = IngestConfig(),
    progress: Progress = _no_progress,
) -> IngestReport:
    """Turns a capture folder into a dataset directory (see the module docstring).

    Raises:
        RawnerfError: no usable image, too few posed frames, an existing output
            without ``overwrite``, (with ``strict``) any bad file, or,
            with ``masks``, a missing folder, a posed image without a mask, a mask
            that is unreadable or of the wrong size, or masks all empty or all full.
    """
    out = Path(out_dir)
    if out.exists() and not config.overwrite:
        raise RawnerfError(out, "already exists; pass --overwrite to replace it")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    capture = find_capture(capture_dir)
    masks = None if config.masks is None else _find_masks(Path(config.masks))
    timings["discover_s"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        recovered = _clear_interrupted(out)
        if out.exists() and not config.overwrite:  # moved back just now
            raise RawnerfError(out, "already exists (recovered from an interrupted ingest); pass --overwrite to replace it")
        with atomic_directory(out, overwrite=config.overwrite) as tmp:
            report = _ingest_into(capture, masks, tmp, config, progress, timings)
    return dataclasses.replace(report, dataset=out, recovered=tuple(recovered))


def _first_shape(capture: Capture, config: IngestConfig) -> tuple[int, int]:
    errors = []
    for p in capture.images:
        try:
            return probe_shape(p, capture.kind, config.exposure_time_s, config.limits)
        except RawnerfError as exc:
            if config.strict:
                raise
            errors.append(str(exc))
    raise RawnerfError(capture.root, "no usable image: " + "; ".join(errors[:5]))


def _find_masks(folder: Path) -> dict[str, Path]:
    """The mask files of a mask folder by stem (nothing is opened yet)."""
    if not folder.exists():
        raise RawnerfError(folder, "no such mask folder")
    if not folder.is_dir():
        raise RawnerfError(folder, "is not a folder; --masks takes a folder of one mask image per frame")
    try:
        entries = sorted(folder.iterdir())
    except OSError as exc:
        raise RawnerfError(folder, f"cannot list the mask folder ({exc.strerror or exc})") from None
    found: dict[str, Path] = {}
    for p in entries:
        if p.suffix.lower() not in MASK_SUFFIXES:
            continue
        if p.stem in found:
            raise RawnerfError(folder, f"two masks for {p.stem}: {found[p.stem].name} and {p.name}; keep one")
        found[p.stem] = p
    return found


def _write_masks(
    root: Path,
    masks: dict[str, Path],
    folder: Path,
    names: Sequence[str],
    posed: Sequence[bool],
    shape: tuple[int, int],
    config: IngestConfig,
    kind: str,
    progress: Progress,
) -> list[MaskEntry | None]:
    """Reads the mask of every posed frame into ``root/masks.npy`` (N, H, W) float16; per frame, its entry.

    Unposed frames keep a slot of zeros and the entry None.
    """
    from concurrent.futures import ThreadPoolExecutor

    wanted = [k for k, p in enumerate(posed) if p]
    missing = [names[k] for k in wanted if names[k] not in masks]
    if missing:
        shown = ", ".join(missing[:10]) + (f" and {len(missing) - 10} more" if len(missing) > 10 else "")
        raise RawnerfError(
            folder,
            f"no mask for {len(missing)} of the {len(wanted)} posed images: {shown} "
            f"(a mask is named like its image: {missing[0]}.png, .tif or .jpg)",
        )
    out = np.lib.format.open_memmap(root / MASKS, mode="w+", dtype=np.float16, shape=(len(names), *shape))
    entries: list[MaskEntry | None] = [None] * len(names)
    workers = max(1, config.workers or os.cpu_count() or 1)

    def load(k: int) -> np.ndarray:
        return read_mask(masks[names[k]], shape, kind == "raw", config.limits)

    # Threads overlap the reads of the files; chunks bound the masks held in memory at once.
    with ThreadPoolExecutor(workers) as pool:
        for start in range(0, len(wanted), 2 * workers):
            chunk = wanted[start : start + 2 * workers]
            for k, mask in zip(chunk, pool.map(load, chunk)):
                out[k] = mask  # fractions of 4 sites are exact in float16
                path = masks[names[k]]
                entries[k] = MaskEntry(path.name, sha256_of(path), float(np.mean(mask, dtype=np.float64)))
            progress("masks", start + len(chunk), len(wanted))
    out.flush()
    del out
    fractions = [e.fraction for e in entries if e is not None]
    if fractions and max(fractions) == 0:
        raise RawnerfError(folder, f"all {len(fractions)} masks are empty (no nonzero pixel): nothing marks the object")
    if fractions and min(fractions) == 1:
        raise RawnerfError(folder, f"all {len(fractions)} masks are full (no zero pixel): nothing marks the background")
    return entries


def _ingest_into(
    capture: Capture,
    masks: dict[str, Path] | None,
    tmp: Path,
    config: IngestConfig,
    progress: Progress,
    timings: dict[str, float],
) -> IngestReport:
    t0 = time.perf_counter()
    shape = _first_shape(capture, config)
    n = len(capture.images)
    images_path, saturated_path = tmp / IMAGES, tmp / SATURATED
    np.lib.format.open_memmap(images_path, mode="w+", dtype=np.float16, shape=(n, *shape, 3)).flush()
    np.lib.format.open_memmap(saturated_path, mode="w+", dtype=np.bool_, shape=(n, *shape)).flush()
    run_sfm = config.poses == "sfm" or (config.poses == "auto" and capture.pose_source is None)
    if config.poses == "file" and capture.pose_source is None:
        raise RawnerfError(capture.root, "--poses file given but no sparse/0, poses_bounds.npy or transforms.json found")
    proxy_dir = tmp / "sfm" / "images"
    # Camera JPEGs (processed, denoised) beat proxies, but SfM shares one camera: all or none.
    use_jpegs = len(capture.jpegs) == len(capture.images)
    if run_sfm and not use_jpegs:
        proxy_dir.mkdir(parents=True)
    jobs = [
        DecodeJob(
            index=i,
            source=str(p),
            kind=capture.kind,
            images_path=str(images_path),
            saturated_path=str(saturated_path),
            shape=shape,
            proxy_path=str(proxy_dir / f"{p.stem}.png") if run_sfm and not use_jpegs else None,
            proxy_max_side=config.proxy_max_side,
            exposure_time_s=config.exposure_time_s,
            limits=config.limits,
        )
        for i, p in enumerate(capture.images)
    ]
    workers = config.workers or min(os.cpu_count() or 1, len(jobs))
    frames = _decode_all(jobs, workers, progress)
    timings["decode_s"] = time.perf_counter() - t0
    bad = [f for f in frames if f.error is not None]
    if bad and config.strict:
        f = bad[0]
        raise RawnerfError(f.source, f.error or "unreadable")
    good = [f for f in frames if f.error is None]
    if not good:
        raise RawnerfError(capture.root, "no usable image: " + "; ".join(f"{Path(f.source).name}: {f.error}" for f in bad[:5]))
    dropped = [(p.name, reason) for p, reason in capture.ignored]  # e.g. EXRs beside raws
    dropped += [(Path(f.source).name, f.error or "") for f in bad]

    t1 = time.perf_counter()
    plan = plan_exposures([_exposure_settings(f) for f in good])
    timings["exposure_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    from .posing import pose_frames

    names = [Path(f.source).stem for f in good]
    sfm_images = {n: capture.jpegs[n] if use_jpegs else proxy_dir / f"{n}.png" for n in names}
    # Binned frames are half the mosaic; the focal length's factor holds for any image of the frame.
    focal = focal_from_metadata([f.metadata for f in good], 2 * shape[1], 2 * shape[0])
    posed = pose_frames(capture, names, sfm_images, shape, tmp / "sfm", config, progress, proxies=not use_jpegs, focal=focal)
    timings["poses_s"] = time.perf_counter() - t2
    for name, reason in posed.dropped:
        dropped.append((name, reason))

    mask_entries: list[MaskEntry | None] = [None] * len(good)
    if masks is not None and config.masks is not None:
        t_masks = time.perf_counter()
        is_posed = [posed.world_from_cam.get(name) is not None for name in names]
        mask_entries = _write_masks(tmp, masks, Path(config.masks), names, is_posed, shape, config, capture.kind, progress)
        timings["masks_s"] = time.perf_counter() - t_masks

    t3 = time.perf_counter()
    kept_index = [f.index for f in good]
    _compact_arrays(tmp, kept_index, n)
    records = []
    posed_rank = 0
    for k, f in enumerate(good):
        name = names[k]
        pose = posed.world_from_cam.get(name)
        if pose is not None:
            split = "test" if config.holdout_every and posed_rank % config.holdout_every == 0 else "train"
            posed_rank += 1
        else:
            split = "unposed"
        try:
            source = str(Path(f.source).resolve().relative_to(capture.root.resolve()))
        except ValueError:
            source = Path(f.source).name
        world_from_cam = None
        if pose is not None:
            world_from_cam = np.array(pose, dtype=np.float64)
            world_from_cam.setflags(write=False)
        records.append(
            Frame(
                name=name,
                source=source,
                sha256=f.sha256,
                split=split,
                exposure_time_s=f.metadata.get("exposure_time_s"),
                iso=f.metadata.get("iso"),
                f_number=f.metadata.get("f_number"),
                relative_exposure=plan.relative[k],
                exposure_group=plan.group[k],
                cfa_pattern=f.cfa_pattern,
                black_level=tuple(tuple(row) for row in f.black_level),
                white_level=f.white_level,
                mean_signal=f.mean_signal,
                saturated_fraction=f.saturated_fraction,
                problems=tuple(f.problems),
                develop=_develop_transform(f) if capture.kind == "raw" else None,
                metadata=f.metadata,
                world_from_cam=world_from_cam,
                near_far=posed.near_far.get(name),
                mask=mask_entries[k],
            )
        )
    masks_file = masks_source = mask_mean = None
    if masks is not None and config.masks is not None:
        stored = [e.fraction for e in mask_entries if e is not None]
        masks_file, masks_source = MASKS, str(Path(config.masks).resolve())
        mask_mean = float(np.mean(stored)) if stored else None
    posed.write_transforms(tmp / TRANSFORMS, records)
    timings["write_s"] = time.perf_counter() - t3

    t4 = time.perf_counter()
    _write_nerfstudio_images(tmp, records, plan.reference_group, masks_file, config.workers, progress)
    timings["nerfstudio_s"] = time.perf_counter() - t4
    manifest = Manifest(
        format=FORMAT_NAME,
        version=FORMAT_VERSION,
        created_by=f"rawnerf {__version__}",
        capture=str(capture.root.resolve()),
        kind=capture.kind,
        images_file=IMAGES,
        saturated_file=SATURATED,
        image_shape=shape,
        intrinsics=posed.intrinsics,
        rig=posed.rig,
        scene=posed.scene,
        pose_source=posed.source,
        pose_report=posed.report,
        holdout_every=config.holdout_every,
        exposure=ExposureGroups(plan.reference_group, plan.group_settings, plan.stops_spanned),
        dropped=tuple(DroppedImage(a, b) for a, b in dropped),
        frames=tuple(records),
        masks_file=masks_file,
        masks_source=masks_source,
        mask_mean_fraction=mask_mean,
        timings=timings,
    )
    write_manifest(tmp / MANIFEST, manifest)
    size = sum(p.stat().st_size for p in tmp.rglob("*") if p.is_file())
    return IngestReport(
        dataset=tmp,
        frames=tuple(frames),
        kept=len(good),
        posed=posed_rank,
        dropped=tuple(dropped),
        timings=timings,
        size_bytes=size,
        pose_report=posed.report,
        masks=sum(e is not None for e in mask_entries),
    )


def _write_nerfstudio_images(
    root: Path, records: Sequence[Frame], reference_group: int, masks_file: str | None, workers: int, progress: Progress
) -> None:
    """The 8-bit images (and masks) of the posed frames that transforms.json names (:mod:`.nerfstudio`)."""
    from .nerfstudio import plan_scene_display, write_display_frames

    images = np.load(root / IMAGES, mmap_mode="r", allow_pickle=False)
    saturated = np.load(root / SATURATED, mmap_mode="r", allow_pickle=False)
    masks = None if masks_file is None else np.load(root / masks_file, mmap_mode="r", allow_pickle=False)
    display = plan_scene_display(images, records, reference_group)
    write_display_frames(root, images, saturated, masks, records, display, progress, workers)


def _compact_arrays(root: Path, kept: list[int], n: int) -> None:
    """Drops the slots of frames that failed to decode (rewrites the arrays if any did)."""
    if kept == list(range(n)):
        return
    for name in (IMAGES, SATURATED):
        src = np.load(root / name, mmap_mode="r", allow_pickle=False)
        tmp = root / f".{name}.compact.npy"
        dst = np.lib.format.open_memmap(tmp, mode="w+", dtype=src.dtype, shape=(len(kept), *src.shape[1:]))
        for j, i in enumerate(kept):
            dst[j] = src[i]
        dst.flush()
        del src, dst
        os.replace(tmp, root / name)
