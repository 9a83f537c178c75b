"""Developing many files: one job per input, in this process or in worker processes.

A :class:`Job` is one input (a raw file or a linear EXR, as :func:`rawnerf.isp.expand_inputs`
classifies it) and the files it becomes; developing it (:func:`develop_file`) reads,
develops, encodes and writes them and gives back a small :class:`JobResult`: its time,
size and note, or its one-line error (a bad input never raises out of here).

:func:`develop_all` runs a list of jobs:

- in this process (:func:`develop_in_process`), the next input decoded in a background
  thread while one develops (LibRaw releases the GIL), so one develop already keeps
  about two threads busy;
- or in worker processes (:func:`develop_in_workers`), one file each in flight, so at
  most one decoded image per worker is in memory. Workers are started with "spawn" (the
  parent may hold threads, or JAX, that fork would copy mid-state) and import no JAX; a
  worker that dies fails only the file it held and is replaced. Ctrl-C stops them at
  once; their unfinished outputs are removed (every output is written to a temporary
  name and renamed).

:func:`choose_workers` sizes the pool: one worker per :data:`CORES_PER_WORKER` cores,
at most one per input, capped so the workers' peak memory (:func:`peak_bytes_per_file`)
fits in half the available memory, and none for a few small files.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import glob
import multiprocessing
import os
import signal
import time
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from ..rawio import Limits, RawnerfError, input_file_size
from .develop import DevelopParams, plan_develop
from .inputs import LoadedInput, load_input
from .output import OutputOptions, write_developed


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


def develop_all(
    jobs: list[Job], workers: int, params: DevelopParams, options: OutputOptions, limits: Limits
) -> Iterator[tuple[int, JobResult]]:
    """(index, result) of every job as it is done: in ``workers`` processes, or in this one for 1."""
    if workers <= 1:
        return develop_in_process(jobs, params, options, limits)
    return develop_in_workers(jobs, workers, params, options, limits)
