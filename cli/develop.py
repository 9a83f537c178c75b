"""``rawnerf-develop``: develop camera raw files (or linear EXRs) to PNG, JPEG, TIFF or linear EXR.

    rawnerf-develop IMG_0001.dng -o IMG_0001.png
    rawnerf-develop shoot/ -o developed/ --format png exr --ev 1 --tonemap reinhard

A thin wrapper over :mod:`rawnerf.isp`: each input is classified and loaded
(:func:`rawnerf.isp.expand_inputs`, :func:`rawnerf.isp.load_input`), its develop
resolved (:func:`rawnerf.isp.plan_develop`) and written
(:func:`rawnerf.isp.write_developed`). While one image develops, the next one is
decoded in a background thread (LibRaw releases the GIL). A bad input is
reported on one line and skipped; the exit status is 1 if any input failed.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Annotated, Literal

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
from ..rawio import Limits, RawnerfError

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
    jpeg_quality: int = _OUTPUT.jpeg_quality
    """JPEG quality, 1-100."""
    exr_pixel: Literal["half", "float"] = _OUTPUT.exr_pixel
    """EXR pixel type; half values beyond 65504 are written as float (with a warning)."""
    views: Literal["test", "train", "path"] = "test"
    """For a trained run: render the held-out views, the training views, or a camera path
    (a spiral for forward-facing captures, an orbit for 360 ones)."""
    path_frames: int = 60
    """For a trained run with --views path: frames of the path."""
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
    job: Job
    seconds: float
    megapixels: float = 0.0
    note: str = ""
    error: str = ""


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
    options = OutputOptions(png_bits=config.bit_depth, jpeg_quality=config.jpeg_quality, exr_pixel=config.exr_pixel)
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

    if len(config.inputs) == 1 and config.inputs[0].is_dir():
        from ..nerf.training.rundir import is_run_dir

        if is_run_dir(config.inputs[0]):
            return render_run(config)
    err = Console(stderr=True, highlight=False)
    try:
        params, options = params_from_config(config)
        limits = config.limits
        jobs = plan_jobs(config)
    except RawnerfError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1

    results: list[JobResult] = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True) as progress, ThreadPoolExecutor(1) as reader:
        task = progress.add_task("developing", total=len(jobs))
        pending: Future | None = reader.submit(load_input, jobs[0].source, jobs[0].kind, limits=limits)
        for i, job in enumerate(jobs):
            progress.update(task, description=f"developing {job.source.name}")
            start = time.perf_counter()
            current, pending = pending, None
            if i + 1 < len(jobs):
                # Decode the next input while this one develops.
                pending = reader.submit(load_input, jobs[i + 1].source, jobs[i + 1].kind, limits=limits)
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    loaded = current.result()
                    note = develop_job(job, loaded, params, options)
                for w in caught:
                    progress.console.print(f"{PROG}: warning: {w.message}", markup=False, soft_wrap=True)
                results.append(JobResult(job, time.perf_counter() - start, loaded.megapixels, note))
            except RawnerfError as exc:
                # A develop stage's error may not know the file: the line must name it.
                named = exc if exc.path is not None else RawnerfError(job.source, exc.reason)
                progress.console.print(f"{PROG}: error: {named} (skipped)", markup=False, soft_wrap=True)
                results.append(JobResult(job, time.perf_counter() - start, error=str(named)))
            progress.advance(task)
    print_summary(results)
    return 1 if any(r.error for r in results) else 0


def print_summary(results: list[JobResult]) -> None:
    """A table of every input: outputs, size, time and throughput, and the totals."""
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
        total_s = sum(r.seconds for r in results)
        total_mp = sum(r.megapixels for r in ok)
        per = total_s / max(len(results), 1)
        table.add_row(
            "total", f"{len(ok)} ok, {len(results) - len(ok)} failed", f"{total_mp:.1f}", f"{total_s:.2f}",
            f"{total_mp / total_s:.1f}" if total_s > 0 else "-", f"{per:.2f} s per image",
        )  # fmt: skip
    Console(highlight=False, width=max(100, Console().width)).print(table)


def main(argv: list[str] | None = None) -> None:
    try:
        config = tyro.cli(DevelopConfig, args=argv, prog=PROG, description=DESCRIPTION)
    except RawnerfError as exc:  # an option the library's config refuses (a limit that is not positive)
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        sys.exit(1)
    sys.exit(run(config))


if __name__ == "__main__":
    main()
