"""``rawnerf-develop``: develop camera raw files (or linear EXRs) to PNG, JPEG, TIFF or linear EXR.

    rawnerf-develop IMG_0001.dng -o IMG_0001.png
    rawnerf-develop shoot/ -o developed/ --format png exr --ev 1 --tonemap reinhard

A thin wrapper over :mod:`rawnerf.isp`: each input is classified and loaded
(:func:`rawnerf.isp.expand_inputs`, :func:`rawnerf.isp.load_input`), its develop
resolved (:func:`rawnerf.isp.plan_develop`) and written
(:func:`rawnerf.isp.write_developed`). A bad input is reported on one line and
skipped; the exit status is 1 if any input failed.

Several inputs are developed by :func:`rawnerf.isp.batch.develop_all`: in worker
processes (``--workers``, default one per two CPU cores, fewer when memory is short,
none for a few small files), or in this process with the next input decoded in a
background thread; Ctrl-C stops the workers and leaves no partial file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ..isp import (
    DevelopParams,
    OutputOptions,
    expand_inputs,
)
from ..isp.batch import Job, JobResult, choose_workers, develop_all, largest_input_sites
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
Several inputs are developed in parallel, one file per worker process (--workers: one per two
CPU cores by default, since one develop keeps two threads busy; fewer when memory is short);
Ctrl-C stops them and leaves no partial file.

A trained run's directory (from rawnerf-train) as the one INPUT renders the scene instead:
OUTPUT is a folder that receives, per view, NAME.exr (linear), NAME.png (developed with one
exposure for all views, so a path does not flicker; NAME_ev+2.png ... for several --ev),
NAME_depth.exr and NAME_depth.png. --aperture renders them through a thin lens instead of a
pinhole (synthetic depth of field; rays averaged in linear HDR, so highlights bloom into bokeh
discs); the depth files stay the pinhole's.

Examples:

  rawnerf-develop IMG_0001.dng -o IMG_0001.png
  rawnerf-develop shoot/ -o developed/ --format png exr --ev 1 --tonemap reinhard
  rawnerf-develop night.arw -o night.exr --auto-exposure-percentile 0 --exr-pixel float
  rawnerf-develop IMG_0001.dng -o IMG_0001.tif --white-balance custom --wb-gains 2.1 1 1.6
  rawnerf-develop run/ -o renders/ --views path --ev -2 0 2
  rawnerf-develop run/ -o bokeh/ --aperture 0.03 --focus-distance 2.5 --lens-samples 32
  rawnerf-develop run/ -o bokeh/ --aperture 0.03 --defocus preview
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
    aperture: Annotated[float | None, tyro.conf.arg(help_behavior_hint="(default: none, a pinhole)")] = None
    """For a trained run: render through a thin lens of this radius, in the normalised scene units of
    the run (those of the depth EXRs and --focus-distance; a forward-facing capture's nearest content
    is at depth 1 or beyond, a 360 capture's content fills the unit sphere). A radius, not an f-number: an f-number needs the scene's size in metres, which a
    capture posed by structure from motion does not know. The command prints the largest circle of
    confusion (blur radius in pixels) it gives; blur grows with it linearly."""
    focus_distance: Annotated[float | None, tyro.conf.arg(help_behavior_hint="(default: auto-focus)")] = None
    """For a trained run with --aperture: camera depth of the plane in focus, normalised scene units
    (as in NAME_depth.exr). Left out: the median depth of the first view's centre, kept for every view."""
    lens_samples: Annotated[int | None, tyro.conf.arg(help_behavior_hint="(default: 16)")] = None
    """For a trained run with --aperture and --defocus rays: rays per pixel over the lens (more: smoother
    bokeh, time grows in proportion)."""
    defocus: Annotated[Literal["rays", "preview"] | None, tyro.conf.arg(help_behavior_hint="(default: rays)")] = None
    """For a trained run with --aperture: rays (the field traced through the lens, exact, --lens-samples x
    the time) or preview (the pinhole render blurred by its own depth map: fast, but only as good as
    the run's depth, and approximate at occlusion edges; for choosing a focus and aperture)."""
    path: Path | None = None
    """For a trained run with --views path: a camera path file (JSON, as rawnerf-view's "save path"
    writes it) to render instead of the spiral or orbit; its keyframes are interpolated to its
    own frame count, else to --path-frames."""
    workers: int = 0
    """Files developed at once, each in its own process (0: one per two CPU cores, since one
    develop already keeps two threads busy, fewer when memory is short, none for a few small
    files); 1 develops everything in this process."""
    limits: Annotated[Limits, tyro.conf.OmitArgPrefixes] = Limits()
    """File size and declared dimensions refused before decoding (the library's limits)."""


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
    lens_flags = [flag for flag, value in (("--aperture", config.aperture), ("--focus-distance", config.focus_distance),
                  ("--lens-samples", config.lens_samples), ("--defocus", config.defocus)) if value is not None]  # fmt: skip
    if lens_flags:
        raise RawnerfError(config.inputs[0] if config.inputs else None,
                           f"{', '.join(lens_flags)}: a thin lens is for a trained run's renders, and this is not a run directory")  # fmt: skip
    return params, options


def defocus_from_config(config: DevelopConfig):  # noqa: ANN201
    """The thin lens of a trained run's renders (:class:`rawnerf.nerf.outputs.defocus.DefocusOptions`),
    or None for a pinhole.

    Raises:
        RawnerfError: lens options without --aperture, or values out of range.
    """
    from ..nerf.outputs.defocus import DefocusOptions

    if config.aperture is None:
        given = [f for f, v in (("--focus-distance", config.focus_distance), ("--lens-samples", config.lens_samples),
                                ("--defocus", config.defocus)) if v is not None]  # fmt: skip
        if given:
            raise RawnerfError(None, f"{', '.join(given)}: only with --aperture (the lens radius)")
        return None
    if not config.aperture > 0:
        raise RawnerfError(None, f"--aperture {config.aperture} must be a positive lens radius (scene units)")
    if config.focus_distance is not None and not config.focus_distance > 0:
        raise RawnerfError(None, f"--focus-distance {config.focus_distance} must be a positive depth (scene units)")
    samples = 16 if config.lens_samples is None else config.lens_samples
    if samples < 1:
        raise RawnerfError(None, f"--lens-samples {samples} must be at least 1")
    return DefocusOptions(aperture_radius=config.aperture, focus_distance=config.focus_distance, samples=samples,
                          method=config.defocus or "rays")  # fmt: skip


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
    t0 = time.perf_counter()
    try:
        options = ExportOptions(views=config.views, evs=tuple(config.ev), params=params, display_format=formats[0],
                                path_frames=config.path_frames, defocus=defocus_from_config(config))  # fmt: skip
        if config.path is not None:
            if config.views != "path":
                raise RawnerfError(config.path, "--path (a camera path file) needs --views path")
            options = dataclasses.replace(options, path_file=config.path)
        run_ = load_run(config.inputs[0])
        records = export_views(run_, config.output, options)
    except RawnerfError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    print(f"{PROG}: rendered {config.views} views of {config.inputs[0]} (step {run_.step}) into {config.output}: "
          f"{export_summary(records)}, {time.perf_counter() - t0:.1f} s in all")  # fmt: skip
    if records and "lens" in records[0]:
        lens = records[0]["lens"]
        how = f"{lens['samples']} rays per pixel" if lens["method"] == "rays" else "depth-aware preview"
        focus = " (auto-focus: the median depth of the first view's centre)" if lens["autofocus"] else ""
        print(f"{PROG}: thin lens: focus distance {lens['focus_distance']:.4g}{focus}, aperture radius "
              f"{lens['aperture_radius']:.4g} scene units, {how}; largest circle of confusion "
              f"{max(r['lens']['largest_coc_px'] for r in records):.1f} px (radius, over each view's 1-99 % depth range)")  # fmt: skip
    return 0


def _may_be_run_dir(path: Path) -> bool:
    """A folder with a config.json, as every run has: only then is the run check worth importing JAX (~2 s)."""
    return path.is_dir() and (path / "config.json").is_file()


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
