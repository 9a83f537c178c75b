"""Benchmark: does ``rawnerf-train --minutes M`` take M minutes, start to exit?

Makes a demo-sized dataset once (the ``dark-room`` capture of ``rawnerf-demo``:
24 frames of 512x384 mosaics, binned to 256x192, every 8th held out, ingested with
its true poses as ``rawnerf-ingest --poses file`` does), then runs the real command
as a subprocess for each budget (M = 1, 2, 3 by default), one after another, and
compares the command's wall time (measured from outside: interpreter start to
exit) with its budget. It also reports how the command says it spent the time
(metrics.json's ``time``: load+analysis, probe, compile, training, evaluation,
other), the evaluation's time against the estimate the plan set aside for it,
and the load average before and after each run (the machine is shared).

Output: a table, and ``bench/results/minutes.json``.

Run: ``.venv/bin/python -m bench.minutes [--minutes 1 2 3] [--preset fast]``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import tyro

from .common import print_table, write_json

REPO = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class MinutesConfig:
    minutes: tuple[float, ...] = (1.0, 2.0, 3.0)
    """Budgets to run, minutes (each a separate command)."""
    preset: str = "fast"
    """The --preset of every run."""
    views: int = 24
    """Raw frames of the capture (the demo's 24)."""
    width: int = 512
    """Mosaic width (the demo's 512; the height is 3/4 of it)."""
    workdir: Path | None = None
    """Keep the capture, dataset and runs here (default: a temporary folder, removed)."""
    seed: int = 0


def command_time(dataset: Path, out: Path, minutes: float, preset: str = "fast", *extra: str) -> dict[str, Any]:
    """Runs ``rawnerf-train DATASET -o OUT --minutes M --preset P`` in a fresh interpreter.

    Returns its wall time (``wall_s``, interpreter start to exit), exit code, the load
    average before and after, and metrics.json's ``time`` object (None if it failed).
    """
    cmd = [sys.executable, "-m", "rawnerf.cli.train", str(dataset), "-o", str(out), "--minutes", f"{minutes:g}",
           "--preset", preset, *extra]  # fmt: skip
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    metrics_path = out / "metrics.json"
    record = json.loads(metrics_path.read_text()) if proc.returncode == 0 and metrics_path.is_file() else {}
    return {
        "command": " ".join(["rawnerf-train", *cmd[3:]]),
        "minutes": minutes,
        "budget_s": minutes * 60.0,
        "wall_s": wall,
        "returncode": proc.returncode,
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "time": record.get("time"),
        "steps": record.get("steps"),
        "raw_psnr_vs_clean": (record.get("held_out") or {}).get("raw_psnr_vs_clean"),
        "printed": [line for line in proc.stdout.splitlines() if line.startswith(("time:", "model: probe"))],
        "warnings": [line for line in proc.stderr.splitlines() if "warning" in line or "error" in line],
    }


def rows(runs: list[dict[str, Any]]) -> list[list[Any]]:
    out = []
    for r in runs:
        t = r["time"] or {"stages_s": {}, "used_s": float("nan")}
        st = t["stages_s"]
        reserved = t.get("evaluation_reserved_s")
        out.append([
            f"{r['minutes']:g}", f"{r['wall_s']:.1f}", f"{100 * (r['wall_s'] / r['budget_s'] - 1):+.1f} %", f"{t['used_s']:.1f}",
            *(f"{st.get(k, float('nan')):.1f}" for k in ("load", "probe", "compile", "training", "evaluation", "other")),
            "-" if reserved is None else f"{reserved:.1f}", r["steps"],
            "-" if t.get("stopped_at") is None else t["stopped_at"],
            " ".join(f"{v:.1f}" for v in r["load_before"]),
        ])  # fmt: skip
    return out


HEADER = ["M", "wall s", "vs budget", "used s", "load", "probe", "compile", "training", "evaluation", "other",
          "eval reserved", "steps", "stopped at", "load avg before"]  # fmt: skip


def main(cfg: MinutesConfig) -> None:
    from .scoring import make_dataset

    root = Path(cfg.workdir) if cfg.workdir else Path(tempfile.mkdtemp(prefix="bench-minutes-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        ds, _ = make_dataset(root / "demo", cfg.views, cfg.width, cfg.seed, "file", holdout_every=8)
        runs = []
        for m in cfg.minutes:
            out = root / f"run_{m:g}min"
            r = command_time(ds, out, m, cfg.preset)
            runs.append(r)
            print(f"--minutes {m:g}: {r['wall_s']:.1f} s (exit {r['returncode']})", *r["printed"], *r["warnings"], sep="\n  ", flush=True)
        print_table(f"rawnerf-train --minutes M --preset {cfg.preset} on {cfg.views} frames of {cfg.width}x{cfg.width * 3 // 4} "
                    "(stages in seconds, from metrics.json)", HEADER, rows(runs))  # fmt: skip
        write_json("minutes", {
            "command": " ".join([".venv/bin/python", "-m", "bench.minutes", *sys.argv[1:]]),
            "date": time.strftime("%Y-%m-%d %H:%M %Z"),
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
            "dataset": {"views": cfg.views, "mosaic": [cfg.width, cfg.width * 3 // 4], "holdout_every": 8, "poses": "true (file)"},
            "runs": runs,
        })  # fmt: skip
    finally:
        if cfg.workdir is None:
            import shutil

            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main(tyro.cli(MinutesConfig))
