"""Shared helpers for the benchmark scripts: interleaved median timing, tables, JSON.

Timings on this shared 2-core machine swing up to 2x between runs, so variants are
run interleaved in one process and the median of several rounds is reported.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rawnerf.rawio import write_json as atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"


def time_interleaved(variants: Mapping[str, Callable[[], Any]], rounds: int = 7, warmup: int = 1) -> dict[str, dict[str, float]]:
    """Runs each variant once per round, in turn; returns median/min/max seconds per variant."""
    samples: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(warmup + rounds):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            fn()
            dt = time.perf_counter() - t0
            if r >= warmup:
                samples[name].append(dt)
    return {
        name: {"median_s": statistics.median(s), "min_s": min(s), "max_s": max(s), "rounds": len(s)}
        for name, s in samples.items()
    }


def peak_rss_of(snippet: str, setup: str = "") -> float:
    """Peak resident memory (MiB) that ``snippet`` adds, measured in a fresh interpreter.

    ``setup`` runs first (imports); the peak is VmHWM after the snippet minus VmRSS
    before it, so import costs are left out. This counts C allocations too (LibRaw).
    """
    code = f"""
import resource
{setup}
def _status(key):
    for line in open('/proc/self/status'):
        if line.startswith(key):
            return int(line.split()[1])
before = _status('VmRSS:')
# Reset the high-water mark so imports do not count.
open('/proc/self/clear_refs', 'w').write('5')
{snippet}
print((_status('VmHWM:') - before) / 1024)
"""
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ram_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def _version(package: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict[str, Any]:
    """What the numbers were measured on (no heavy imports: package versions from their metadata)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "cpus_usable": usable,
        "processor": platform.processor() or platform.machine(),
        "cpu_model": _cpu_model(),
        "ram_gib": _ram_gib(),
        "system": f"{platform.system()} {platform.release()}",
        "versions": {p: _version(p) for p in ("jax", "jaxlib", "numpy", "optax", "rawpy")},
        "load_average": os.getloadavg(),
    }


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    cells = [[str(h) for h in header]] + [[_fmt(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n{title}")
    for k, row in enumerate(cells):
        print("  ".join(v.rjust(w) if k and i else v.ljust(w) for i, (v, w) in enumerate(zip(row, widths))))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_json(name: str, payload: Mapping[str, Any]) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    atomic_write_json(path, {"machine": machine(), **payload}, allow_nan=True)
    print(f"\nwrote {path}")
    return path
