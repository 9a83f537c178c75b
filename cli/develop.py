"""``rawnerf-develop``: develop camera raw files (or linear EXRs) to PNG, JPEG, TIFF or linear EXR.

    rawnerf-develop IMG_0001.dng -o IMG_0001.png
    rawnerf-develop shoot/ -o developed/ --format png exr --ev 1 --tonemap reinhard

A thin wrapper over :mod:`rawnerf.isp`: each input is classified and loaded
(:func:`rawnerf.isp.expand_inputs`, :func:`rawnerf.isp.load_input`), its develop
resolved (:func:`rawnerf.isp.plan_develop`) and written
(:func:`rawnerf.isp.write_developed`). A bad input is reported on one line and
skipped; the exit status is 1 if any input failed.

Several inputs are developed in worker processes (``--workers``, default one per
CPU core, fewer when memory is short, none for a few small files): each worker reads, develops, encodes and
writes one file at a time and sends back a small :class:`JobResult`, so at most
one file per worker is in memory. Workers are started with "spawn" (the parent
may hold threads, or JAX, that fork would copy mid-state); they import no JAX. With
one worker (or one input) everything runs in this process instead, the next input
decoded in a background thread while one develops (LibRaw releases the GIL).
Ctrl-C stops the workers at once; their unfinished outputs are removed (every
output is written to a temporary name and renamed).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import glob
import multiprocessing
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from ..isp import (
    DevelopParams,
    LoadedInput,
    OutputOptions,
    expand_inputs,
    load_input,
    plan_develop,
    write_developed,
)
from ..isp.output import SUFFIX_FORMATS
from ..rawio import Limits, RawnerfError, input_file_size

PROG = "rawnerf-develop"
# The library's defaults, so the options cannot drift from them (this command maps its flags
# onto DevelopParams and OutputOptions for raw files and onto ExportOptions for a run).
_DEVELOP = DevelopParams()
_OUTPUT = OutputOptions()
FormatName = Literal["png", "jpg", "tif", "exr"]


DESCRIPTION = """\
Develop camera raw files (DNG, ARW, NEF, CR2, ...) or linear EXRs into viewable or HDR images.

The pipeline follows the DNG specification: white balance; camera RGB -> XYZ -> linear Rec.709
through the file's own colour matrices (interpolated for the white's colour temperature,
ForwardMatrix when present, Bradford adaptation); highlight clipping; exposure; an optional
tone map; the sRGB curve. Raw files are developed at half resolution: each 2x2 Bayer tile
becomes one pixel, nothing is interpolated. EXR inputs are linear (converted to Rec.709 by
their chromaticities when they carry other primaries): only exposure, tone map and encoding
apply. Pixels are rotated upright by the EXIF orientation.

With one input, OUTPUT may be a file whose suffix picks the format: .png (8 or 16 bit, see the
option --bit-depth), .jpg, .tif (16 bit) or .exr (linear and unclipped, Rec.709 chromaticities;
see the option --exr-pixel). With several inputs or a folder, OUTPUT is a folder and each input
is written as NAME.FORMAT for every --format given. Existing outputs are replaced, inputs are
never touched. A bad input is reported on one line and skipped; the exit status is then 1.
Several inputs are developed in parallel, one file per worker process (--workers: one per two
CPU cores by default, since one develop keeps two threads busy; fewer when memory is short);
Ctrl-C stops them and leaves no partial file.

A trained run's directory (from rawnerf-train) as the one INPUT renders the scene instead:
OUTPUT is a folder that receives, per view, NAME.exr (linear), NAME.png (developed with one
exposure for all views, so a path does not flicker; NAME_ev+2.png ... for several --ev),
NAME_depth.exr and NAME_depth.png.

Examples:

  rawnerf-develop IMG_0001.dng -o IMG_0001.png
  rawnerf-develop shoot/ -o developed/ --format png exr --ev 1 --tonemap reinhard
  rawnerf-develop night.arw -o night.exr --auto-exposure-percentile 0 --exr-pixel float
  rawnerf-develop IMG_0001.dng -o IMG_0001.tif --white-balance custom --wb-gains 2.1 1 1.6
  rawnerf-develop run/ -o renders/ --views path --ev -2 0 2
"""


@dataclasses.dataclass(frozen=True)
class DevelopConfig:
    """Options of ``rawnerf-develop`` (see ``DESCRIPTION``)."""

    inputs: Annotated[tyro.conf.Positional[tuple[Path, ...]], tyro.conf.arg(metavar="INPUT...")]
    """Raw files, linear EXR files, or folders of them (not searched recursively)."""
    output: Annotated[Path, tyro.conf.arg(aliases=("-o",))]
    """Output file (one input; suffix .png, .jpg, .tif or .exr) or output folder."""
    format: tuple[FormatName, ...] = ("png",)
    """Format(s) written into an output folder, e.g. --format png exr."""
    ev: tuple[float, ...] = (0.0,)
    """Exposure offset in stops, on top of auto-exposure (or of BaselineExposure when it is off).
    For a trained run several values write an exposure sweep: NAME_ev-2.png, NAME_ev+0.png, ..."""
    white_balance: Literal["as-shot", "daylight", "auto", "custom"] = _DEVELOP.white_balance
    """as-shot: the camera's white; daylight: CIE D65; auto: gray world; custom: --wb-gains."""
    wb_gains: tuple[float, float, float] | None = None
    """Camera R G B multipliers for --white-balance custom, e.g. 2.1 1 1.6."""
    auto_exposure_percentile: float = _DEVELOP.auto_exposure_percentile or 0.0
    """Map this percentile of the linear image to white; 0 turns auto-exposure off."""
    tonemap: Literal["none", "reinhard", "aces"] = _DEVELOP.tonemap
    """Global tone map: none (clip at white), reinhard (luminance, keeps hue), aces (filmic S-curve)."""
    tonemap_white: float = _DEVELOP.tonemap_white
    """For reinhard: the (exposed) luminance that becomes white."""
    bit_depth: Literal[8, 16] = _OUTPUT.png_bits
    """Bits per channel of PNG outputs (TIFF is always 16, JPEG 8)."""
    png_compression: Literal["huffman", "none"] = _OUTPUT.png_compression
    """PNG compression: huffman (entropy-coded rows), or none (stored rows: encoding ~15x
    faster, files ~1.4x larger; for a folder developed to be read once)."""
    jpeg_quality: int = _OUTPUT.jpeg_quality
    """JPEG quality, 1-100."""
    exr_pixel: Literal["half", "float"] = _OUTPUT.exr_pixel
    """EXR pixel type; half values beyond 65504 are written as float (with a warning)."""
    views: Literal["test", "train", "path"] = "test"
    """For a trained run: render the held-out views, the training views, or a camera path
    (a spiral for forward-facing captures, an orbit for 360 ones)."""
    path_frames: int = 60
    """For a trained run with --views path: frames of the path."""
    workers: int = 0
    """Files developed at once, each in its own process (0: one per two CPU cores, since one
    develop already keeps two threads busy, fewer when memory is short, none for a few small
    files); 1 develops everything in this process."""
    limits: Annotated[Limits, tyro.conf.OmitArgPrefixes] = Limits()
    """File size and declared dimensions refused before decoding (the library's limits)."""


@dataclasses.dataclass(frozen=True)
class Job:
    """One input and the files it becomes."""

    source: Path
    kind: str
    outputs: tuple[Path, ...]


@dataclasses.dataclass(frozen=True)
class JobResult:
    """What developing one input gave: its time (s) and size (Mpix) and note, or its one-line error.

    Small, so that a worker process sends it back instead of the image.
    """

    job: Job
    seconds: float
    megapixels: float = 0.0
    note: str = ""
    error: str = ""
    warnings: tuple[str, ...] = ()


def _resolved(path: Path) -> Path:
    """The real path, links followed; unlike ``Path.resolve`` it returns (not raises) on a link loop."""
    return Path(os.path.realpath(path))


def plan_jobs(config: DevelopConfig) -> list[Job]:
    """Expands the inputs and names every output (see ``DevelopConfig``).

    Raises:
        RawnerfError: missing inputs, an unknown output suffix, an output file for
            several inputs, two inputs with the same name, or an output that is an input.
    """
    if not config.inputs:
        raise RawnerfError(None, "no inputs given")
    files = expand_inputs(list(config.inputs))
    out = config.output
    inputs = {_resolved(p) for p, _ in files}
    if _resolved(out) in inputs:
        raise RawnerfError(out, "output would overwrite an input")
    suffix = out.suffix.lower()
    single_file = (
        len(files) == 1 and not any(p.is_dir() for p in config.inputs) and suffix in SUFFIX_FORMATS and not out.is_dir()
    )
    if single_file:
        jobs = [Job(files[0][0], files[0][1], (out,))]
    else:
        if out.exists() and not out.is_dir():
            raise RawnerfError(out, "exists and is not a folder; several inputs need an output folder")
        if suffix in SUFFIX_FORMATS and not out.is_dir():
            raise RawnerfError(out, f"{len(files)} inputs need an output folder, not a {suffix} file")
        if suffix and suffix not in SUFFIX_FORMATS and not out.is_dir():
            raise RawnerfError(out, f"unknown output format {suffix!r}; use .png, .jpg, .tif or .exr (or a folder)")
        formats = tuple(dict.fromkeys(config.format))
        jobs = [Job(path, kind, tuple(out / f"{path.stem}.{fmt}" for fmt in formats)) for path, kind in files]
    seen: dict[Path, Path] = {}
    for job in jobs:
        for target in job.outputs:
            key = _resolved(target)
            if key in inputs:
                raise RawnerfError(target, "output would overwrite an input")
            if key in seen:
                raise RawnerfError(job.source, f"has the same name as {seen[key]}: both would write {target}")
            seen[key] = job.source
    return jobs


def params_from_config(config: DevelopConfig) -> tuple[DevelopParams, OutputOptions]:
    """The library's develop settings and output options for the command's options."""
    if len(config.ev) != 1:
        raise RawnerfError(None, "several --ev values (an exposure sweep) are for a trained run's renders")
    params = DevelopParams(
        white_balance=config.white_balance,
        wb_gains=config.wb_gains,
        ev=config.ev[0],
        auto_exposure_percentile=config.auto_exposure_percentile or None,
        tonemap=config.tonemap,
        tonemap_white=config.tonemap_white,
    )
    options = OutputOptions(png_bits=config.bit_depth, png_compression=config.png_compression,
                            jpeg_quality=config.jpeg_quality, exr_pixel=config.exr_pixel)  # fmt: skip
    if config.workers < 0:
        raise RawnerfError(None, f"--workers {config.workers} must be 0 (one per two CPU cores) or more")
    return params, options


def develop_job(job: Job, loaded: LoadedInput, params: DevelopParams, options: OutputOptions) -> str:
    """Develops one loaded input into its outputs; returns a short note (white, exposure)."""
    plan = plan_develop(
        loaded.rgb, loaded.metadata, params, saturated=loaded.saturated, colour=loaded.colour, source=str(job.source)
    )
    for target in job.outputs:
        write_developed(
            target,
            loaded.rgb,
            plan,
            saturated=loaded.saturated,
            orientation=loaded.orientation,
            options=options,
            metadata=loaded.metadata,
            source=str(job.source),
        )
    colour = plan.colour
    white = f"{colour.white_balance}" + (f" {colour.cct_k:.0f} K" if colour.cct_k else "")
    return f"{white}; exposure x{plan.exposure_gain:.3g}"


def _develop(job: Job, load: Callable[[], LoadedInput], params: DevelopParams, options: OutputOptions) -> JobResult:
    """Loads (``load``) and develops one input; a bad input gives its one-line error instead of raising."""
    start = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            loaded = load()
            note = develop_job(job, loaded, params, options)
    except RawnerfError as exc:
        # A develop stage's error may not know the file: the line must name it.
        named = exc if exc.path is not None else RawnerfError(job.source, exc.reason)
        return JobResult(job, time.perf_counter() - start, error=str(named))
    messages = tuple(str(w.message) for w in caught)
    return JobResult(job, time.perf_counter() - start, loaded.megapixels, note, warnings=messages)


def develop_file(job: Job, params: DevelopParams, options: OutputOptions, limits: Limits = Limits()) -> JobResult:
    """Reads, develops, encodes and writes one input (what a worker does with each job)."""
    return _develop(job, lambda: load_input(job.source, job.kind, limits=limits), params, options)


def develop_in_process(
    jobs: list[Job], params: DevelopParams, options: OutputOptions, limits: Limits
) -> Iterator[tuple[int, JobResult]]:
    """Develops ``jobs`` in turn in this process; yields (index, result) as each is done.

    The next input is decoded in a background thread while one develops.
    """
    with ThreadPoolExecutor(1) as reader:
        pending = reader.submit(load_input, jobs[0].source, jobs[0].kind, limits=limits)
        for i, job in enumerate(jobs):
            current = pending
            if i + 1 < len(jobs):
                pending = reader.submit(load_input, jobs[i + 1].source, jobs[i + 1].kind, limits=limits)
            yield i, _develop(job, current.result, params, options)


# Peak memory of one worker developing one file, measured on an 18 Mpix ARW: 151 MiB
# above the imports for an 8-bit PNG, 245 MiB for a 16-bit one (8.8 and 14.2 bytes per
# sensor site), on top of the ~100 MiB that Python, numpy, LibRaw and OpenImageIO take.
_PEAK_BYTES_PER_SITE = 16
_WORKER_BYTES = 128 << 20
_SITES_PER_EXR_PIXEL = 4  # an EXR pixel is a developed 2x2 tile's worth
# A worker takes ~0.5 s (and a core) to start, about what developing 15 Mpix takes:
# below this many sensor sites in all, one process with its decode thread is as quick.
_POOL_MIN_SITES = 50_000_000


def _declared_sites(job: Job) -> int | None:
    """The sensor sites an input's header declares (4 per EXR pixel), or None when it cannot be read."""
    try:
        if job.kind == "exr":
            import OpenImageIO as oiio

            inp = oiio.ImageInput.open(str(job.source))
            if inp is None:
                return None
            spec = inp.spec()
            inp.close()
            return _SITES_PER_EXR_PIXEL * int(spec.width) * int(spec.height)
        import rawpy

        raw = rawpy.RawPy()
        try:
            raw.open_file(str(job.source))  # the header only: nothing is decoded
            return int(raw.sizes.raw_width) * int(raw.sizes.raw_height)
        finally:
            raw.close()
    except Exception:  # noqa: BLE001 - an estimate: the worker reports what is wrong with the file
        return None


def largest_input_sites(jobs: list[Job], limits: Limits) -> int:
    """Sensor sites of the largest input (by bytes), from its header: what sizes a worker's memory and work.

    Inputs that are not readable regular files are left out (they fail on their own
    line); an unreadable header counts one site per byte of the file, about what
    losslessly compressed raws hold.
    """
    sizes = []
    for job in jobs:
        with contextlib.suppress(RawnerfError):
            sizes.append((input_file_size(job.source, limits), job))
    if not sizes:
        return 0
    size, job = max(sizes, key=lambda s: s[0])
    return min(_declared_sites(job) or size, limits.max_pixels)


def peak_bytes_per_file(sites: int) -> int:
    """An estimate of one worker's peak memory (bytes) developing an input of ``sites`` sensor sites."""
    return _WORKER_BYTES + _PEAK_BYTES_PER_SITE * sites


def _available_memory_bytes() -> int | None:
    """Memory available to new processes without swapping (Linux's MemAvailable), or None."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _cpu_cores() -> int:
    """CPU cores this process may run on (its affinity, e.g. under taskset or a container's cpuset)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


#: Cores one develop keeps busy: it decodes the next file on a thread while the current one is
#: developed and encoded on two (1.8 runnable threads on average, sampled on the 18 Mpix ARW),
#: so on 2 cores a second worker process only adds its start-up (0.87x the files/s of one,
#: measured under load; bench/develop.py).
CORES_PER_WORKER = 2


def choose_workers(
    requested: int, n_jobs: int, sites: int, *, cores: int | None = None, available_bytes: int | None = None
) -> tuple[int, str]:
    """How many worker processes to use, and why fewer than the default when memory caps them ("" otherwise).

    Args:
        requested: ``--workers``; a number given is used as it is (at most one per
            input). 0 asks for one per :data:`CORES_PER_WORKER` CPU cores, capped so that the workers' peaks
            (:func:`peak_bytes_per_file`) fit in half the available memory, and 1
            when the inputs are too small to repay starting workers.
        n_jobs: inputs.
        sites: sensor sites of the largest input (:func:`largest_input_sites`).
        cores: CPU cores (default: this process's).
        available_bytes: memory available (default: the system's, when known).
    """
    if requested > 0:
        return max(1, min(requested, n_jobs)), ""
    wanted = max(1, min((cores or _cpu_cores()) // CORES_PER_WORKER, n_jobs))
    if wanted == 1 or n_jobs * sites < _POOL_MIN_SITES:
        return 1, ""
    available = available_bytes if available_bytes is not None else _available_memory_bytes()
    if available is None:
        return wanted, ""
    peak = peak_bytes_per_file(sites)
    fit = max(1, (available // 2) // peak)
    if fit >= wanted:
        return wanted, ""
    gib = 1 << 30
    return fit, (f"{fit} worker(s), not {wanted}: a file may take ~{peak / gib:.2g} GiB and "
                 f"{available / gib:.3g} GiB of memory is available (half of it is used)")  # fmt: skip


def _stop_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def _worker_main(conn: Connection, params: DevelopParams, options: OutputOptions, limits: Limits) -> None:
    """A worker process: develops each :class:`Job` ``conn`` brings and sends back its :class:`JobResult`.

    It ends on None, or when the parent is gone. SIGINT is ignored (the parent
    decides what Ctrl-C does, whether it came from the terminal or from ``kill``);
    SIGTERM stops it at once, as an exception, so that the output being written
    removes its temporary file.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        while (job := conn.recv()) is not None:
            try:
                result = develop_file(job, params, options, limits)
            except Exception as exc:  # noqa: BLE001 - a bug, reported on the file's line instead of ending the run
                bug = RawnerfError(job.source, f"unexpected {type(exc).__name__}: {exc} (a bug; --workers 1 shows where)")
                result = JobResult(job, 0.0, error=f"{bug.path}: {bug.reason}")
            conn.send(result)
    except (EOFError, BrokenPipeError):
        pass  # the parent is gone


def _exit_reason(code: int | None) -> str:
    if code is not None and code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
    return f"exit status {code}"


def _remove_temporaries(job: Job) -> None:
    """Removes what a killed worker may have left of ``job``'s outputs (``rawio.atomic_output``'s temporary names)."""
    for target in job.outputs:
        for leftover in target.parent.glob(f".{glob.escape(target.stem)}.*.tmp{glob.escape(target.suffix)}"):
            leftover.unlink(missing_ok=True)


def develop_in_workers(
    jobs: list[Job], workers: int, params: DevelopParams, options: OutputOptions, limits: Limits
) -> Iterator[tuple[int, JobResult]]:
    """Develops ``jobs`` in ``workers`` processes, one file each at a time; yields (index, result) as each is done.

    A worker that dies (a crash in a decoder) fails only the file it held, with a
    one-line error, and is replaced. When the generator is closed early (Ctrl-C),
    the workers are stopped with SIGTERM and waited for. Use it in
    ``contextlib.closing``.
    """
    ctx = multiprocessing.get_context("spawn")
    pending = collections.deque(enumerate(jobs))
    idle: list[tuple[Any, Connection]] = []
    holding: dict[Connection, tuple[Any, int]] = {}  # a busy worker's connection -> (its process, its job's index)

    def start() -> tuple[Any, Connection]:
        ours, theirs = ctx.Pipe()
        process = ctx.Process(target=_worker_main, args=(theirs, params, options, limits), daemon=True,
                              name="rawnerf-develop-worker")  # fmt: skip
        # Started with SIGINT blocked, so a Ctrl-C while it imports cannot print a traceback.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        theirs.close()  # the worker's end: its EOF is how a dead worker shows
        return process, ours

    try:
        idle = [start() for _ in range(min(workers, len(jobs)))]
        while pending or holding:
            while pending and idle:
                process, conn = idle.pop()
                i, job = pending.popleft()
                try:
                    conn.send(job)
                except OSError:  # it died while idle: replace it, the job waits
                    pending.appendleft((i, job))
                    conn.close()
                    idle.append(start())
                    continue
                holding[conn] = (process, i)
            for conn in wait(list(holding)):
                process, i = holding.pop(conn)
                try:
                    result = conn.recv()
                except (EOFError, OSError):  # the worker died: end of file, or a reset
                    process.join()
                    conn.close()
                    reason = f"the develop process died ({_exit_reason(process.exitcode)}) while reading or developing it"
                    result = JobResult(jobs[i], 0.0, error=str(RawnerfError(jobs[i].source, reason)))
                    _remove_temporaries(jobs[i])
                    if pending:
                        idle.append(start())
                else:
                    idle.append((process, conn))
                yield i, result
    finally:
        for process, _ in holding.values():
            process.terminate()
        for process, conn in idle:
            with contextlib.suppress(OSError):
                conn.send(None)
        everyone = [p for p, _ in idle] + [p for p, _ in holding.values()]
        deadline = time.monotonic() + 10.0
        for process in everyone:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():  # stuck in a C call: its temporary output may stay
                process.kill()
                process.join()
        for conn in [c for _, c in idle] + list(holding):
            conn.close()


def render_run(config: DevelopConfig) -> int:
    """Renders a trained run's views (``config.views``) to EXR, developed images and depth."""
    from ..nerf.outputs.export import ExportOptions, export_summary, export_views
    from ..nerf.training.rundir import load_run

    params = DevelopParams(
        white_balance="as-shot",
        auto_exposure_percentile=config.auto_exposure_percentile or None,
        tonemap=config.tonemap,
        tonemap_white=config.tonemap_white,
    )
    formats = [f for f in config.format if f != "exr"] or ["png"]
    options = ExportOptions(views=config.views, evs=tuple(config.ev), params=params, display_format=formats[0],
                            path_frames=config.path_frames)  # fmt: skip
    t0 = time.perf_counter()
    try:
        run_ = load_run(config.inputs[0])
        records = export_views(run_, config.output, options)
    except RawnerfError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    print(f"{PROG}: rendered {config.views} views of {config.inputs[0]} (step {run_.step}) into {config.output}: "
          f"{export_summary(records)}, {time.perf_counter() - t0:.1f} s in all")  # fmt: skip
    return 0


def _may_be_run_dir(path: Path) -> bool:
    """A folder with a config.json, as every run has: only then is the run check worth importing JAX (~2 s)."""
    return path.is_dir() and (path / "config.json").is_file()


def develop_all(
    jobs: list[Job], workers: int, params: DevelopParams, options: OutputOptions, limits: Limits
) -> Iterator[tuple[int, JobResult]]:
    """(index, result) of every job as it is done: in ``workers`` processes, or in this one for 1."""
    if workers <= 1:
        return develop_in_process(jobs, params, options, limits)
    return develop_in_workers(jobs, workers, params, options, limits)


def run(config: DevelopConfig) -> int:
    """Develops every input with a progress bar, prints a summary; returns the exit status."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    if len(config.inputs) == 1 and _may_be_run_dir(config.inputs[0]):
        from ..nerf.training.rundir import is_run_dir

        if is_run_dir(config.inputs[0]):
            return render_run(config)
    start = time.perf_counter()
    err = Console(stderr=True, highlight=False)
    try:
        params, options = params_from_config(config)
        limits = config.limits
        jobs = plan_jobs(config)
    except RawnerfError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    sites = largest_input_sites(jobs, limits) if config.workers == 0 and len(jobs) > 1 else 0
    workers, why = choose_workers(config.workers, len(jobs), sites)
    if why:
        print(f"{PROG}: note: {why}", file=sys.stderr)

    def doing(i: int) -> str:
        return f"developing in {workers} processes" if workers > 1 else f"developing {jobs[i].source.name}"

    results: dict[int, JobResult] = {}
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True) as progress:
        task = progress.add_task(doing(0), total=len(jobs))
        with contextlib.closing(develop_all(jobs, workers, params, options, limits)) as done:
            for i, result in done:
                for message in result.warnings:
                    progress.console.print(f"{PROG}: warning: {message}", markup=False, soft_wrap=True)
                if result.error:
                    progress.console.print(f"{PROG}: error: {result.error} (skipped)", markup=False, soft_wrap=True)
                results[i] = result
                progress.update(task, advance=1, description=doing(min(i + 1, len(jobs) - 1)))
    ordered = [results[i] for i in range(len(jobs))]
    print_summary(ordered, wall_s=time.perf_counter() - start, workers=workers)
    return 1 if any(r.error for r in ordered) else 0


def print_summary(results: list[JobResult], *, wall_s: float | None = None, workers: int = 1) -> None:
    """A table of every input: outputs, size, time and throughput, and the totals.

    Args:
        results: in input order.
        wall_s: the whole run's seconds, for the totals (default: the inputs' own
            seconds added up, which several workers overlap).
        workers: processes that developed them, for the totals' note.
    """
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{PROG}: {len(results)} input(s)", title_justify="left")
    for name in ("input", "output"):
        table.add_column(name)
    for name in ("Mpix", "s", "Mpix/s"):
        table.add_column(name, justify="right")
    table.add_column("white; exposure", overflow="fold")
    for r in results:
        outputs = ", ".join(str(p) for p in r.job.outputs)
        if r.error:
            table.add_row(r.job.source.name, outputs, "-", f"{r.seconds:.2f}", "-", f"FAILED: {r.error}")
        else:
            rate = r.megapixels / r.seconds if r.seconds > 0 else float("inf")
            table.add_row(r.job.source.name, outputs, f"{r.megapixels:.1f}", f"{r.seconds:.2f}", f"{rate:.1f}", r.note)
    ok = [r for r in results if not r.error]
    if len(results) > 1:
        total_s = wall_s if wall_s is not None else sum(r.seconds for r in results)
        total_mp = sum(r.megapixels for r in ok)
        per = total_s / max(len(results), 1)
        rate = f"{len(results) / total_s:.2f} files/s" if total_s > 0 else "-"
        where = f" with {workers} processes" if workers > 1 else ""
        table.add_row(
            "total", f"{len(ok)} ok, {len(results) - len(ok)} failed", f"{total_mp:.1f}", f"{total_s:.2f}",
            f"{total_mp / total_s:.1f}" if total_s > 0 else "-", f"{per:.2f} s per image, {rate}{where}",
        )  # fmt: skip
    Console(highlight=False, width=max(100, Console().width)).print(table)


def main(argv: list[str] | None = None) -> None:
    try:
        config = tyro.cli(DevelopConfig, args=argv, prog=PROG, description=DESCRIPTION)
    except RawnerfError as exc:  # an option the library's config refuses (a limit that is not positive)
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        sys.exit(1)
    try:
        status = run(config)
    except KeyboardInterrupt:
        # Outputs being written have removed their temporary files on the way out.
        print(f"{PROG}: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(status)


if __name__ == "__main__":
    main()
