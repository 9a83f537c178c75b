"""Benchmark: how rawnerf-develop answers raw files we did not make, one file at a time.

The damaged-input corpus (:mod:`bench.damaged`) damages files this project wrote or
ships; this runs the real command on any folder of camera raws from elsewhere, for
example the header-only samples of many cameras in ExifTool's test suite
(``t/images`` of github.com/exiftool/exiftool: Panasonic RW2, Canon CR2/CR3/CRW,
Fujifilm RAF, Nikon NEF, Minolta MRW, Phase One IIQ, Sigma X3F, a DNG), whose pixel
data is absent. For each file: the exit status, whether the command wrote exactly one
standard-error line that starts ``rawnerf-develop: error:`` and names the file (or a
valid PNG), and nothing else, judged by the damaged corpus's own
:func:`bench.damaged_corpus.cli_verdict`: ``clean error``, ``harmless success`` or what
went wrong.

Run: ``.venv/bin/python -m bench.foreign_raws --folder DIR`` (writes
bench/results/foreign_raws.json).
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

import tyro

from .common import print_table, write_json
from .damaged_corpus import CLEAN_ERROR, HARMLESS_SUCCESS, Case, cli_verdict, run_cli

from rawnerf.rawio import RAW_SUFFIXES


@dataclasses.dataclass(frozen=True)
class Args:
    folder: Path
    """A folder of camera raw files (read only)."""


def develop_verdict(index: int, path: Path, work: Path) -> tuple[dict, str]:
    """``rawnerf-develop PATH -o WORK/out.png`` judged as the damaged corpus judges it (either an
    error or a success is acceptable: nobody says what these files hold); (run, verdict)."""
    case = Case(index, "foreign", path.name, str(path), str(path.parent), "either")
    out = work / f"{index:03d}"
    out.mkdir()
    run = run_cli([str(Path(sys.executable).with_name("rawnerf-develop")), str(path), "-o", str(out / "out.png")])

    def valid() -> str:
        from PIL import Image

        with Image.open(out / "out.png") as im:
            im.load()
        return ""

    return run, cli_verdict(case, run, "rawnerf-develop", out, str(path), valid)


def main(args: Args) -> None:
    files = sorted(p for p in args.folder.iterdir() if p.suffix.lower() in RAW_SUFFIXES)
    if not files:
        raise SystemExit(f"{args.folder}: no camera raw files ({', '.join(RAW_SUFFIXES)})")
    rows, cases = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k, path in enumerate(files):
            run, verdict = develop_verdict(k, path, Path(tmp))
            message = run["stderr"].strip().splitlines()[-1] if run["stderr"].strip() else ""
            cases.append({"file": path.name, "bytes": path.stat().st_size, "rc": run["rc"], "verdict": verdict, "stderr": run["stderr"]})
            rows.append([path.name, path.stat().st_size, run["rc"], verdict, message.split(": ", 2)[-1][:90]])
    print_table("rawnerf-develop on raws from elsewhere", ["file", "bytes", "rc", "verdict", "message"], rows)
    bad = sum(c["verdict"] not in (CLEAN_ERROR, HARMLESS_SUCCESS) for c in cases)
    print(f"\n{len(cases) - bad} of {len(cases)} answered cleanly")
    write_json("foreign_raws", {"folder": str(args.folder), "cases": cases, "bad": bad})


if __name__ == "__main__":
    main(tyro.cli(Args))
