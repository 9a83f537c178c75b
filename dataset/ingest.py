"""Ingest: a folder of raw files -> a posed, compact dataset (see :mod:`.format`).

Stages, each timed and reported:

1. **discover** the raws/EXRs, pose files and camera JPEGs (:mod:`.discover`);
2. **decode** every frame in parallel worker processes straight into memory-mapped
   float16 arrays, linting each (exposure, ISO, levels, pattern, problems) and
   writing an 8-bit SfM proxy when SfM will run (:mod:`.decode`);
3. **expose**: relative exposures and exposure groups (:mod:`.exposure`);
4. **pose**: import poses from a file or run SfM on the camera JPEGs or proxies,
   dropping (and reporting) frames that fail to register (:mod:`rawnerf.poses`);
5. **write** the manifest, the split and ``transforms.json``.

Everything is written into a temporary directory beside the output, renamed into
place at the very end: an interrupted or failed ingest leaves nothing behind, and
an existing dataset is replaced only with ``overwrite``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .. import __version__
from ..rawio import Metadata, RawnerfError, atomic_directory
from .decode import DecodedFrame, DecodeJob, decode_frame, probe_shape
from .discover import Capture, find_capture
from .exposure import ExposureSettings, plan_exposures
from .format import FORMAT_NAME, FORMAT_VERSION, IMAGES, MANIFEST, SATURATED, TRANSFORMS, write_manifest

PoseMode = Literal["auto", "sfm", "file"]
OnBadFile = Literal["skip", "fail"]


@dataclasses.dataclass(frozen=True)
class IngestConfig:
    """How to ingest a capture (the CLI's options map onto this one to one)."""

    holdout_every: int = 8  # every Nth posed frame goes to the test split (0: none)
    poses: PoseMode = "auto"  # auto: a pose file if one is there, else SfM
    on_bad_file: OnBadFile = "skip"
    workers: int = 0  # decode processes; 0 = one per CPU
    exposure_time_s: float | None = None  # for files that lack ExposureTime
    proxy_max_side: int = 1024  # SfM proxy size (pixels, longest side)
    min_registered: float = 0.5  # fraction of frames SfM must pose
    sfm_threads: int = -1  # COLMAP threads (-1: all cores; 1: slower but reproducible)
    overwrite: bool = False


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
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(decode_frame, job) for job in jobs]
        for k, fut in enumerate(as_completed(futures)):
            results.append(fut.result())
            progress("decode", k + 1, len(jobs))
    return sorted(results, key=lambda r: r.index)


def _exposure_settings(frame: DecodedFrame) -> ExposureSettings:
    m = frame.metadata
    return ExposureSettings(shutter_s=float(m["exposure_time_s"]), iso=m.get("iso"), f_number=m.get("f_number"))


def _develop_transform(frame: DecodedFrame) -> dict[str, Any] | None:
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
    out = transform.describe()
    out["rec709_from_raw"] = np.round(transform.rec709_from_raw_camera().astype(np.float64), 7).tolist()
    return out


def ingest(
    capture_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: IngestConfig = IngestConfig(),
    progress: Progress = _no_progress,
) -> IngestReport:
    """Turns a capture folder into a dataset directory (see the module docstring).

    Raises:
        RawnerfError: no usable image, too few posed frames, an existing output
            without ``overwrite``, or (with ``on_bad_file="fail"``) any bad file.
    """
    out = Path(out_dir)
    if out.exists() and not config.overwrite:
        raise RawnerfError(out, "already exists; pass --overwrite to replace it")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    capture = find_capture(capture_dir)
    timings["discover_s"] = time.perf_counter() - t0
    with atomic_directory(out, overwrite=config.overwrite) as tmp:
        report = _ingest_into(capture, tmp, config, progress, timings)
    return dataclasses.replace(report, dataset=out)


def _first_shape(capture: Capture, config: IngestConfig) -> tuple[int, int]:
    errors = []
    for p in capture.images:
        try:
            return probe_shape(p, capture.kind, config.exposure_time_s)
        except RawnerfError as exc:
            if config.on_bad_file == "fail":
                raise
            errors.append(str(exc))
    raise RawnerfError(capture.root, "no usable image: " + "; ".join(errors[:5]))


def _ingest_into(
    capture: Capture, tmp: Path, config: IngestConfig, progress: Progress, timings: dict[str, float]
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
        )
        for i, p in enumerate(capture.images)
    ]
    workers = config.workers or min(os.cpu_count() or 1, len(jobs))
    frames = _decode_all(jobs, workers, progress)
    timings["decode_s"] = time.perf_counter() - t0
    bad = [f for f in frames if f.error is not None]
    if bad and config.on_bad_file == "fail":
        f = bad[0]
        raise RawnerfError(f.source, f.error or "unreadable")
    good = [f for f in frames if f.error is None]
    if not good:
        raise RawnerfError(capture.root, "no usable image: " + "; ".join(f"{Path(f.source).name}: {f.error}" for f in bad[:5]))
    dropped = [(Path(f.source).name, f.error or "") for f in bad]

    t1 = time.perf_counter()
    plan = plan_exposures([_exposure_settings(f) for f in good])
    timings["exposure_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    from .posing import pose_frames

    names = [Path(f.source).stem for f in good]
    sfm_images = {n: capture.jpegs[n] if use_jpegs else proxy_dir / f"{n}.png" for n in names}
    posed = pose_frames(capture, names, sfm_images, shape, tmp / "sfm", config, progress, proxies=not use_jpegs)
    timings["poses_s"] = time.perf_counter() - t2
    for name, reason in posed.dropped:
        dropped.append((name, reason))

    t3 = time.perf_counter()
    kept_index = [f.index for f in good]
    _compact_arrays(tmp, kept_index, n)
    frames_json = []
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
        frames_json.append(
            {
                "name": name,
                "source": source,
                "sha256": f.sha256,
                "split": split,
                "exposure_time_s": f.metadata.get("exposure_time_s"),
                "iso": f.metadata.get("iso"),
                "f_number": f.metadata.get("f_number"),
                "relative_exposure": plan.relative[k],
                "exposure_group": plan.group[k],
                "cfa_pattern": f.cfa_pattern,
                "black_level": f.black_level,
                "white_level": f.white_level,
                "mean_signal": f.mean_signal,
                "saturated_fraction": f.saturated_fraction,
                "problems": list(f.problems),
                "develop": _develop_transform(f) if capture.kind == "raw" else None,
                "metadata": f.metadata,
                "world_from_cam": None if pose is None else np.asarray(pose, dtype=np.float64).tolist(),
                "near_far": posed.near_far.get(name),
            }
        )
    manifest: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "created_by": f"rawnerf {__version__}",
        "capture": str(capture.root.resolve()),
        "kind": capture.kind,
        "images_file": IMAGES,
        "saturated_file": SATURATED,
        "image_shape": list(shape),
        "intrinsics": posed.intrinsics,
        "rig": posed.rig,
        "scene": posed.scene,
        "pose_source": posed.source,
        "pose_report": posed.report,
        "holdout_every": config.holdout_every,
        "exposure": {
            "reference_group": plan.reference_group,
            "groups": [dataclasses.asdict(s) for s in plan.group_settings],
            "stops_spanned": plan.stops_spanned,
        },
        "dropped": [{"name": a, "reason": b} for a, b in dropped],
        "images": frames_json,
    }
    posed.write_transforms(tmp / TRANSFORMS, frames_json)
    timings["write_s"] = time.perf_counter() - t3
    manifest["timings"] = timings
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
    )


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
