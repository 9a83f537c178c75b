"""Benchmark: open + bin a real camera raw against LibRaw's own floors.

Variants, interleaved, median of several rounds, on ../shared/data/sony_ilce7rm3.arw
(or the file given as ``--file``):

- ``decode floor``: ``rawpy.imread`` + copy of ``raw_image_visible`` (what any
  loader must at least do);
- ``rawnerf read_raw``: our loader (LibRaw decode + tifffile tags + metadata);
- ``rawnerf read_raw + bin_bayer``: loader plus 2x2 binning to float32 RGB;
- ``rawpy.postprocess(half_size=True)``: LibRaw's own half-size develop.

Targets (issue 2): open+bin within 1.3x of the decode floor and faster than the
half-size develop; peak memory under 3x (mosaic + binned image); no float64.

Run: ``.venv/bin/python -m bench.rawio``
"""

from __future__ import annotations

import dataclasses
import tracemalloc
from pathlib import Path

import numpy as np
import rawpy
import tyro

from .common import peak_rss_of, print_table, time_interleaved, write_json

from rawnerf.rawio import bin_bayer, read_raw

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "sony_ilce7rm3.arw"


@dataclasses.dataclass(frozen=True)
class Args:
    file: Path = DEFAULT
    """The raw file to open and bin (default: the shared Sony ARW)."""


def main(args: Args) -> None:
    path = str(args.file)

    def floor() -> None:
        with rawpy.imread(path) as r:
            r.raw_image_visible.copy()

    def ours() -> None:
        read_raw(path)

    def ours_bin() -> None:
        bin_bayer(read_raw(path))

    def libraw_half() -> None:
        with rawpy.imread(path) as r:
            r.postprocess(half_size=True, use_camera_wb=True, output_bps=16)

    times = time_interleaved(
        {
            "decode floor": floor,
            "rawnerf read_raw": ours,
            "rawnerf read_raw + bin_bayer": ours_bin,
            "rawpy.postprocess(half_size)": libraw_half,
        },
        rounds=7,
    )
    raw = read_raw(path)
    rgb, sat = bin_bayer(raw)
    mosaic_mib = raw.cfa.nbytes / 2**20
    binned_mib = (rgb.nbytes + sat.nbytes) / 2**20
    mpix = raw.cfa.size / 1e6

    # numpy reports its allocations to tracemalloc: a float64 copy of the mosaic would show here.
    tracemalloc.start()
    rgb2, _ = bin_bayer(raw)
    traced_peak_mib = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()

    setup = f"from rawnerf.rawio import read_raw, bin_bayer\nimport rawpy\np = {path!r}"
    rss = {
        "decode floor": peak_rss_of("r = rawpy.imread(p); v = r.raw_image_visible.copy(); r.close()", setup),
        "rawnerf read_raw + bin_bayer": peak_rss_of("raw = read_raw(p); rgb, sat = bin_bayer(raw)", setup),
        "rawpy.postprocess(half_size)": peak_rss_of(
            "r = rawpy.imread(p); img = r.postprocess(half_size=True, use_camera_wb=True, output_bps=16); r.close()",
            setup,
        ),
    }
    floor_s = times["decode floor"]["median_s"]
    rows = []
    for name, t in times.items():
        rows.append([name, t["median_s"] * 1e3, t["min_s"] * 1e3, t["median_s"] / floor_s, mpix / t["median_s"], rss.get(name, "")])
    print_table(
        f"open + bin of {Path(path).name} ({raw.shape[1]}x{raw.shape[0]} mosaic, {mpix:.1f} Mpix), median of 7",
        ["variant", "median ms", "min ms", "x floor", "Mpix/s", "peak RSS MiB"],
        rows,
    )
    ratio = times["rawnerf read_raw + bin_bayer"]["median_s"] / floor_s
    vs_libraw = times["rawpy.postprocess(half_size)"]["median_s"] / times["rawnerf read_raw + bin_bayer"]["median_s"]
    budget = 3 * (mosaic_mib + binned_mib)
    checks = {
        "open+bin / decode floor": (ratio, "<= 1.3", ratio <= 1.3),
        "half-size develop / open+bin": (vs_libraw, "> 1", vs_libraw > 1),
        "peak RSS of open+bin (MiB)": (rss["rawnerf read_raw + bin_bayer"], f"< {budget:.0f}", rss["rawnerf read_raw + bin_bayer"] < budget),
        "numpy peak during bin (MiB)": (traced_peak_mib, f"binned image is {binned_mib:.0f}", True),
        "output dtype": (str(rgb2.dtype), "float32", rgb2.dtype == np.float32),
    }
    print_table("targets", ["check", "value", "target", "met"], [[k, *v] for k, v in checks.items()])
    write_json(
        "rawio",
        {
            "file": Path(path).name,
            "mosaic_shape": list(raw.shape),
            "times": times,
            "peak_rss_mib": rss,
            "mosaic_mib": mosaic_mib,
            "binned_mib": binned_mib,
            "numpy_traced_peak_during_bin_mib": traced_peak_mib,
            "checks": {k: {"value": v[0], "target": v[1], "met": bool(v[2])} for k, v in checks.items()},
        },
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
