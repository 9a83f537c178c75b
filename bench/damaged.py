"""Benchmark: the damaged-input corpus through every entry point, counted per category (issue 9, "Bad input").

The corpus (:mod:`bench.damaged_corpus`: truncations, bit flips, removed and garbage tags,
wrong extensions, empty files, huge declared sizes, JPEG XL and LinearRaw DNGs,
NaN/Inf and truncated EXRs, symlink loops, unreadable entries) is built in a
temporary folder and run through:

1. the library's develop and ingest paths, every file, in worker processes (a
   crash or a hang is counted, not fatal; each worker's memory is capped so that an
   allocation driven by a declared size shows);
2. the real ``rawnerf-develop FILE -o OUT.png`` and ``rawnerf-ingest FOLDER -o DS``
   on a stratified sample (``--per-category`` files of each category);
3. one folder ingest over every damaged file and three good ones, by the library
   and by ``rawnerf-ingest`` (the good files must be ingested, each damaged one
   skipped with exactly one warning line).

Every outcome is a clean error, a harmless success (complete, valid output for a
harmless damage) or a failure: crash, uncaught exception, hang, partial output, out
of memory, unnamed error (not one line naming the file), wrong reason, wrong
success (fatal damage unnoticed), refused (harmless damage refused), bad output,
modified input. The target is 0 failures over at least 500 damaged files.

Run: ``.venv/bin/python -m bench.damaged`` (``--per-category 2`` is the default).
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from collections import Counter
from pathlib import Path

from . import damaged_corpus as damaged
from .common import print_table, write_json

HERE = Path(__file__).resolve().parent

SHARED_ARW = HERE.parent.parent / "shared" / "data" / "sony_ilce7rm3.arw"
COLUMNS = ("files", damaged.CLEAN_ERROR, damaged.HARMLESS_SUCCESS, "crash", "uncaught", "hang", "partial output", "other failures")


def _rows(files: Counter, table: dict[str, dict[str, int]]) -> list[list[object]]:
    rows = []
    for category, counts in table.items():
        other = sum(counts[f] for f in damaged.FAILURES if f not in ("crash", "uncaught", "hang", "partial output"))
        rows.append([category, files[category] if category != "all" else sum(files.values()),
                     *(counts[c] for c in COLUMNS[1:-1]), other])  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-category", type=int, default=2, help="files of each category run through the real command lines")
    ap.add_argument("--workers", type=int, default=2, help="worker processes for the library runs")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before a run counts as a hang")
    ap.add_argument("--arw", type=Path, default=SHARED_ARW, help="camera file cut for the truncated-arw cases")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (its path is printed)")
    args = ap.parse_args()

    work = damaged.make_workdir("rawnerf-bench-damaged-")
    load_before = os.getloadavg()
    timings: dict[str, float] = {}
    try:
        t0 = time.perf_counter()
        corpus = damaged.build_corpus(work / "corpus", arw=args.arw if args.arw.is_file() else None)
        timings["build_s"] = time.perf_counter() - t0
        files = Counter(c.category for c in corpus.cases)
        print(f"corpus: {len(corpus.damaged())} damaged files (+{files['control']} undamaged controls) in "
              f"{len(files) - 1} categories, built in {timings['build_s']:.1f} s; digest {corpus.digest[:16]}")  # fmt: skip
        for note in corpus.notes:
            print(f"note: {note}")

        # 1. The library, every file, both entry points.
        t0 = time.perf_counter()
        results = damaged.run_cases(corpus.cases, work / "library", workers=args.workers, timeout_s=args.timeout)
        timings["library_s"] = time.perf_counter() - t0
        library = {}
        for entry in ("develop", "ingest"):
            table = damaged.summary_table((c.category, v) for c, o, v in results if o["entry"] == entry)
            library[entry] = table
            print_table(f"library {entry} (every file; {timings['library_s']:.1f} s for both entry points)", ("category", *COLUMNS),
                        _rows(files, table))  # fmt: skip
        seconds = sorted(o["seconds"] for _, o, _ in results)
        library_failures = damaged.failures_of(results)
        noise = damaged.worker_output(work / "library")
        if noise:
            library_failures.append(f"libraries printed {len(noise)} characters while decoding: {noise[:300]!r}")

        # 2. The command lines on a stratified sample.
        sample = damaged.stratified(corpus.cases, args.per_category)
        t0 = time.perf_counter()
        cli = damaged.run_cli_cases(sample, work / "cli", timeout_s=max(120.0, args.timeout))
        timings["cli_s"] = time.perf_counter() - t0
        cli_files = Counter(c.category for c in sample)
        cli_table = damaged.summary_table((c.category, v) for c, _, _, v in cli)
        print_table(f"rawnerf-develop and rawnerf-ingest ({len(sample)} files, 2 commands each; {timings['cli_s']:.1f} s)",
                    ("category", *COLUMNS), _rows(cli_files, cli_table))  # fmt: skip
        cli_failures = [f"#{c.index} {c.category} ({c.detail}) {prog}: {v}: rc={run['rc']} {run['stderr'][-300:]}"
                        for c, prog, run, v in cli if v not in (damaged.CLEAN_ERROR, damaged.HARMLESS_SUCCESS)]  # fmt: skip
        cli_seconds = sorted(run["seconds"] for _, _, run, _ in cli)

        # 3. One folder holding every damaged file and three good ones.
        folders = {}
        for how, use_cli in (("library", False), ("rawnerf-ingest", True)):
            t0 = time.perf_counter()
            fr = damaged.run_folder_ingest(corpus, corpus.damaged(), work / f"folder-{'cli' if use_cli else 'lib'}", cli=use_cli,
                                           timeout_s=600.0)  # fmt: skip
            verdicts = Counter(fr.verdicts.values())
            folders[how] = {
                "status": fr.status, "message": fr.message[:300], "seconds": time.perf_counter() - t0,
                "frames_kept": len(fr.kept), "good_files_kept": fr.good_kept, "warning_lines": len(fr.warnings),
                "files_warned_more_than_once": sum(n > 1 for n in Counter(n for n, _ in fr.warnings).values()),
                "stray_stderr_lines": list(fr.stray_lines[:10]), "verdicts": dict(verdicts),
            }  # fmt: skip
        print_table(
            f"folder ingest: {len(corpus.damaged())} damaged files + {len(damaged.GOOD_NAMES)} good ones",
            ("by", "status", "good kept", "frames kept", "warnings", "clean skips", "harmless kept", "failures", "s"),
            [[how, f["status"], f["good_files_kept"], f["frames_kept"], f["warning_lines"], f["verdicts"].get(damaged.CLEAN_ERROR, 0),
              f["verdicts"].get(damaged.HARMLESS_SUCCESS, 0),
              sum(v for k, v in f["verdicts"].items() if k not in (damaged.CLEAN_ERROR, damaged.HARMLESS_SUCCESS)),
              f["seconds"]] for how, f in folders.items()],
        )  # fmt: skip

        totals = {entry: t["all"] for entry, t in library.items()}
        failures = library_failures + cli_failures
        for how, f in folders.items():
            bad = {k: v for k, v in f["verdicts"].items() if k not in (damaged.CLEAN_ERROR, damaged.HARMLESS_SUCCESS)}
            if f["status"] != "success" or not f["good_files_kept"] or f["stray_stderr_lines"] or bad:
                failures.append(f"folder ingest by {how}: {f['status']} {bad} {f['stray_stderr_lines'][:3]} {f['message']}")
        print(f"\n{len(corpus.damaged())} damaged files; failures: {len(failures)}")
        for line in failures[:40]:
            print(f"  {line}")
        write_json(
            "damaged",
            {
                "corpus": {"damaged_files": len(corpus.damaged()), "controls": files["control"], "per_category": dict(files),
                           "digest": corpus.digest, "notes": list(corpus.notes)},
                "library": library,
                "library_totals": totals,
                "library_seconds_per_run": {"median": seconds[len(seconds) // 2], "max": seconds[-1]},
                "library_stray_output_chars": len(noise),
                "cli": {"files": len(sample), "table": cli_table,
                        "seconds_per_run": {"median": cli_seconds[len(cli_seconds) // 2], "max": cli_seconds[-1]}},
                "folder_ingest": folders,
                "failures": failures,
                "timings": timings,
                "load_average": {"before": load_before, "after": os.getloadavg()},
            },
        )  # fmt: skip
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
