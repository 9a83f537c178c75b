"""Benchmark: how rawnerf-develop answers raw files we did not make, one file at a time.

The damaged-input corpus (:mod:`bench.damaged`) damages files this project wrote or
ships; this runs the real command on any folder of camera raws from elsewhere, for
example the header-only samples of many cameras in ExifTool's test suite
(``t/images`` of github.com/exiftool/exiftool: Panasonic RW2, Canon CR2/CR3/CRW,
Fujifilm RAF, Nikon NEF, Minolta MRW, Phase One IIQ, Sigma X3F, a DNG), whose pixel
data is absent. For each file: the exit status, whether the command wrote exactly one
standard-error line that starts ``rawnerf-develop: error:`` and names the file (or a
valid PNG), and nothing else; the verdict is ``clean error``, ``developed`` or what
went wrong.

Run: ``.venv/bin/python -m bench.foreign_raws --folder DIR`` (writes
bench/results/foreign_raws.json).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tempfile
from pathlib import Path

import tyro

from .common import print_table, write_json

from rawnerf.rawio import RAW_SUFFIXES


@dataclasses.dataclass(frozen=True)
class Args:
    folder: Path
    """A folder of camera raw files (read only)."""


def verdict(path: Path, rc: int, stderr: str, out: Path) -> str:
    """``clean error``, ``developed``, or what is wrong with the command's answer."""
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    if "Traceback" in stderr or rc not in (0, 1):
        return f"uncaught (rc {rc})"
    if rc == 1:
        if any(out.parent.iterdir()):
            return "partial output"
        if len(lines) != 1:
            return f"{len(lines)} stderr lines"
        ok = lines[0].startswith("rawnerf-develop: error: ") and str(path) in lines[0]
        return "clean error" if ok else "unnamed error"
    return "developed" if out.is_file() and not lines else "bad output"


def main(args: Args) -> None:
    files = sorted(p for p in args.folder.iterdir() if p.suffix.lower() in RAW_SUFFIXES)
    if not files:
        raise SystemExit(f"{args.folder}: no camera raw files ({', '.join(RAW_SUFFIXES)})")
    develop = str(Path(sys.executable).with_name("rawnerf-develop"))
    rows, cases = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k, path in enumerate(files):
            out = Path(tmp) / f"{k:03d}" / "out.png"
            out.parent.mkdir()
            proc = subprocess.run([develop, str(path), "-o", str(out)], capture_output=True, text=True, timeout=120)
            v = verdict(path, proc.returncode, proc.stderr, out)
            message = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
            cases.append({"file": path.name, "bytes": path.stat().st_size, "rc": proc.returncode, "verdict": v, "stderr": proc.stderr})
            rows.append([path.name, path.stat().st_size, proc.returncode, v, message.split(": ", 2)[-1][:90]])
    print_table("rawnerf-develop on raws from elsewhere", ["file", "bytes", "rc", "verdict", "message"], rows)
    bad = sum(c["verdict"] not in ("clean error", "developed") for c in cases)
    print(f"\n{len(cases) - bad} of {len(cases)} answered cleanly")
    write_json("foreign_raws", {"folder": str(args.folder), "cases": cases, "bad": bad})


if __name__ == "__main__":
    main(tyro.cli(Args))
