"""Benchmark: ingest throughput against the LibRaw decode floor, and peak memory, for a large capture.

One run: a synthetic capture of N frames (default 200, 512x384 mosaics) is made with
``rawnerf-synth``'s library, its true poses written as a transforms.json beside the
raws (so the pose stage is the importer, and the numbers are about decoding and
storage), then

- ``decode floor``: ``rawpy.imread`` + ``raw_image_visible`` copy of every file, one
  process (images/s);
- ``ingest``: :func:`rawnerf.dataset.ingest.ingest` with 1 and with 2 worker
  processes: images/s, time per stage, peak resident memory of the parent and of
  the largest worker, dataset size on disk vs the raw files.

A second, smaller run (``--sfm-views``, default 40) ingests with SfM on the
proxies, to show what the pose stage costs.

Run: ``.venv/bin/python -m bench.ingest`` (``--views 40`` for a quick run).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import rawpy

from .common import print_table, write_json

from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.presets import preset_by_name
from rawnerf.synth.files import capture_files


def _capture(root: Path, views: int, jpeg: bool) -> Path:
    preset = dataclasses.replace(preset_by_name("dark-room"), views=views, test_views=1, jpeg=jpeg)
    make_capture(root, preset, seed=0)
    return root


def _decode_floor(files: list[Path]) -> float:
    t0 = time.perf_counter()
    for p in files:
        with rawpy.imread(str(p)) as r:
            r.raw_image_visible.copy()
    return time.perf_counter() - t0


def _peak_mib(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=200)
    ap.add_argument("--sfm-views", type=int, default=40)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="rawnerf-bench-ingest-"))
    rows, results = [], {}
    try:
        t0 = time.perf_counter()
        cap = _capture(work / "capture", args.views, jpeg=False)
        synth_s = time.perf_counter() - t0
        write_true_poses(cap)
        files = sorted(capture_files(cap).raw_folder.iterdir())
        raw_bytes = sum(p.stat().st_size for p in files)
        floor = min(_decode_floor(files) for _ in range(2))
        rows.append(["decode floor (1 process)", len(files), floor, len(files) / floor, "", "", ""])
        results["decode_floor_s"] = floor
        for workers in (1, 2):
            out = work / f"dataset_{workers}"
            self_before = _peak_mib(resource.RUSAGE_SELF)
            t = time.perf_counter()
            report = ingest(cap, out, IngestConfig(workers=workers))
            dt = time.perf_counter() - t
            children = _peak_mib(resource.RUSAGE_CHILDREN)
            parent = _peak_mib(resource.RUSAGE_SELF)
            rows.append([f"ingest, {workers} worker(s)", report.kept, dt, report.kept / dt, parent, children if workers > 1 else "", report.size_bytes / 2**20])
            results[f"ingest_workers_{workers}"] = {
                "seconds": dt,
                "images_per_s": report.kept / dt,
                "timings": report.timings,
                "peak_rss_parent_mib": parent,
                "peak_rss_parent_before_mib": self_before,
                "peak_rss_largest_worker_mib": children,
                "dataset_mib": report.size_bytes / 2**20,
                "x_decode_floor": dt / floor,
            }
        results["raw_files_mib"] = raw_bytes / 2**20
        results["views"] = len(files)
        results["synth_s"] = synth_s
        print_table(
            f"ingest of {len(files)} frames of 512x384 (raw files {raw_bytes / 2**20:.0f} MiB), load {os.getloadavg()[0]:.1f}",
            ["variant", "images", "seconds", "images/s", "peak RSS parent MiB", "peak RSS worker MiB", "dataset MiB"],
            rows,
        )
        if args.sfm_views:
            cap2 = _capture(work / "capture_sfm", args.sfm_views, jpeg=False)
            t = time.perf_counter()
            report = ingest(cap2, work / "dataset_sfm", IngestConfig(workers=2))
            dt = time.perf_counter() - t
            results["ingest_sfm"] = {"views": args.sfm_views, "seconds": dt, "posed": report.posed, "timings": report.timings, "pose_report": report.pose_report}
            print_table(
                f"ingest with SfM on raw-derived proxies, {args.sfm_views} frames",
                ["posed", "seconds", "decode s", "poses s"],
                [[f"{report.posed}/{args.sfm_views}", dt, report.timings["decode_s"], report.timings["poses_s"]]],
            )
        results["loadavg"] = os.getloadavg()
        write_json("ingest", results)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
