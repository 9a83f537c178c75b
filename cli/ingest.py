"""rawnerf-ingest: a folder of raw files -> a posed dataset, in one command."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated

import tyro

from ..dataset.config import IngestConfig
from ..rawio import RawnerfError


@dataclasses.dataclass(frozen=True)
class IngestCommand:
    """Turn a folder of camera raw files (DNG, ARW, NEF, CR2, RAF, ... or EXR) into a posed dataset.

    Every frame is checked and binned to half-resolution linear camera RGB, stored as
    float16 arrays beside a JSON manifest with its metadata, exposure and develop
    matrix. Poses come from a COLMAP model, poses_bounds.npy or transforms.json found
    in the folder, or else from structure-from-motion (pycolmap) on the camera JPEGs or
    on proxies developed from the raws, so dark captures still pose. Frames that cannot
    be read or posed are reported and left out. With --masks, a per-image object mask
    is stored beside each posed frame for training a mask head. The output is written
    to a temporary directory and renamed at the end.
    """

    capture_dir: Annotated[Path, tyro.conf.Positional]
    """Folder with the raw files (or a raw/ sub-folder)."""
    output: Annotated[Path, tyro.conf.arg(aliases=["-o"])]
    """Dataset directory to create."""
    config: Annotated[IngestConfig, tyro.conf.OmitArgPrefixes, tyro.conf.arg(name="")] = IngestConfig()
    """How to ingest: rawnerf.dataset.ingest.IngestConfig, the library's own config."""


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"


def run(args: IngestCommand) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from ..dataset.ingest import ingest

    console = Console(stderr=True)
    config = args.config
    t0 = time.perf_counter()
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TimeElapsedColumn(), console=console, transient=True) as bar:  # fmt: skip
            tasks: dict[str, int] = {}

            def progress(stage: str, done: int, total: int) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.update(tasks[stage], completed=done, total=total)

            report = ingest(args.capture_dir, args.output, config, progress)
    except RawnerfError as exc:
        print(f"rawnerf-ingest: error: {exc}", file=sys.stderr)  # one line, never wrapped
        return 1
    table = Table(title=f"{len(report.frames)} input files", title_justify="left")
    for col in ("file", "exposure", "ISO", "f/", "black", "white", "CFA", "problems"):
        table.add_column(col, no_wrap=col != "problems")
    for f in report.frames:
        name = Path(f.source).name
        if f.error is not None:
            table.add_row(name, "", "", "", "", "", "", f"[red]skipped: {f.error}[/red]")
            continue
        m = f.metadata
        shutter = m.get("exposure_time_s")
        exposure = f"1/{1 / shutter:.0f} s" if shutter and shutter < 0.3 else f"{shutter:g} s"
        blacks = sorted({round(v) for row in f.black_level for v in row}) if f.black_level else []
        table.add_row(
            name,
            exposure,
            f"{m.get('iso') or '?':g}" if m.get("iso") else "?",
            f"{m.get('f_number'):.1f}" if m.get("f_number") else "?",
            "/".join(str(b) for b in blacks),
            f"{f.white_level:g}" if f.white_level else "",
            f.cfa_pattern,
            "; ".join(f.problems),
        )
    out = Console()
    out.print(table)
    out.print(report.pose_report, highlight=False)
    if report.masks:
        out.print(f"object masks: {report.masks} stored from {config.masks}", highlight=False)
    for name, reason in report.dropped:
        print(f"rawnerf-ingest: warning: left out {name}: {reason}", file=sys.stderr)
    for leftover in report.recovered:
        print(f"rawnerf-ingest: note: cleared {leftover}, left by an interrupted ingest", file=sys.stderr)
    t = report.timings
    out.print(
        f"{report.posed} of {len(report.frames)} images posed ({report.kept} decoded) -> {report.dataset} "
        f"({_fmt_bytes(report.size_bytes)}); "
        + ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in t.items())
        + f"; total {time.perf_counter() - t0:.1f} s",
        highlight=False,
    )
    return 0


def main(argv: list[str] | None = None) -> None:
    try:
        args = tyro.cli(IngestCommand, args=argv, prog="rawnerf-ingest")
    except RawnerfError as exc:  # an option the library's config refuses (a limit that is not positive)
        print(f"rawnerf-ingest: error: {exc}", file=sys.stderr)
        sys.exit(1)
    sys.exit(run(args))


if __name__ == "__main__":
    main(sys.argv[1:])
