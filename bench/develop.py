"""Benchmark: the half-size develop against LibRaw, for speed and for colour agreement.

Speed (interleaved rounds, median), on ../shared/data/sony_ilce7rm3.arw or the file
given as the first argument; output 16-bit sRGB arrays of the same size:

- ``libraw file -> uint16``: ``rawpy.imread`` + ``postprocess(half_size=True,
  use_camera_wb=True, no_auto_bright=True, gamma=(2.4, 12.92), output_bps=16)``;
- ``rawnerf file -> uint16``: ``read_raw`` + ``bin_bayer`` + ``plan_develop``
  (as-shot white, auto-exposure 97th percentile) + ``develop_display_codes(16)``;
- the same two from an already decoded file (LibRaw's ``postprocess`` alone on an
  unpacked RawPy; our bin + plan + develop on a read RawImage): the develop
  itself, without the LibRaw decode both share;
- ``rawnerf file -> PNG`` (8 and 16 bit): the whole command's work, file written.

Per stage, for one file as ``rawnerf-develop`` handles it (interleaved rounds,
median, one process): decode (``load_input``: LibRaw's decode and our 2x2 bin),
develop (``plan_develop`` + ``develop_display_codes`` + orientation), encode
(``encode_png``, Huffman-coded and stored) and write (the bytes to a temporary
name, renamed); their sum against ``develop_file``, the job a worker runs.

A folder: ``rawnerf-develop DIR/*.arw -o OUT`` on ``--copies`` copies of the file,
each variant a fresh process timed from start to exit (interleaved rounds, median),
with ``--workers 1`` (in this process, the next file decoded in a thread),
``--workers 2`` (two worker processes), each with ``--png-compression huffman`` and
``none``, and a plain sequential ``rawpy.postprocess(half_size=True)`` loop that
writes nothing. The outputs of ``--workers 1`` and ``--workers 2`` must be
byte-identical, and their pixels those of the library's develop, so the colour
agreement below holds for them unchanged.

Agreement with LibRaw (mean and 95th-percentile CIEDE2000 and PSNR of the sRGB
images, Lab under D65, colour's ``delta_E``), for the real ARW and three
synthetic DNGs written with ``write_dng`` from a colour chart
(:mod:`bench.colour_oracle`):

- ``syn-d65``: one ColorMatrix (the ARW's LibRaw table matrix, D65), D65 white;
- ``syn-dual-3200K``: ColorMatrix1 for illuminant A (a made-up variation of the
  D65 one) and ColorMatrix2 for D65, a 3200 K white: the DNG path interpolates
  in mired and adapts with Bradford, LibRaw uses the D65 matrix as is;
- ``syn-forward-5500K``: as above plus ForwardMatrix1/2 (fitted differently,
  as real profiles are), a 5500 K white: the DNG path uses the ForwardMatrix,
  LibRaw ignores it.

Each is developed with LibRaw's own matrix (``rgb_cam`` from
``raw.color_matrix`` for DNGs, from ``rgb_xyz_matrix`` the dcraw way for the ARW)
passed in as the colour transform, which must agree with LibRaw (target mean
dE2000 <= 1), and with the DNG-spec transform, whose difference is the measured
cost of LibRaw's shortcuts. For the synthetic files the chart itself is the
ground truth of the DNG model, so both are also compared with it.

What still differs with LibRaw's own matrix (measured on the ARW: mean dE2000
0.06, p95 0.34; imitating the first and last point below, in the diagnostic row
``libraw_matrix_and_clipping_vs_libraw``, brings it to 0.03 / 0.07, max 6.4):

- LibRaw subtracts black in unsigned integers, so noise below black is 0 before
  white balance and matrix; we keep the negatives through the matrix and clip
  after it (unbiased shadows, slightly different shadow colours);
- LibRaw works in 16-bit integers (scaled, truncated, then a 64k-entry gamma
  table solved numerically for (2.4, 12.92)); we stay in float32 until the
  final rounding;
- LibRaw's highlight mode 0 clips every white-balanced camera channel at 1; we
  clip only pixels with a saturated site, so a few unsaturated pixels whose
  red or blue exceeds 1 after white balance differ (the max dE, at 0.004 % of
  the ARW's pixels).

What differs deliberately with the DNG-spec transform: the white is adapted
with Bradford in XYZ (not a diagonal in camera space), the ColorMatrix is
interpolated for the white's temperature, and ForwardMatrix is used when
present. Both are exact for a D65 white with a D65 matrix (``syn-d65``).

Run: ``.venv/bin/python -m bench.develop [FILE] [--copies 8] [--rounds 3]`` (writes
bench/results/develop.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import rawpy

from .common import print_table, write_json

from rawnerf.cli.develop import DevelopConfig, params_from_config, plan_jobs
from rawnerf.isp.batch import develop_file
from rawnerf.isp import (
    DevelopParams,
    OutputOptions,
    colour_transform_from_matrix,
    develop_display_codes,
    encode_png,
    load_input,
    plan_develop,
    srgb_to_linear,
    write_developed,
)
from rawnerf.isp.stages import orient
from rawnerf.isp.colour_dng import D65_XY, neutral_from_white_xy, profile_from_metadata
from .colour_oracle import colour_chart, load_colour, raw_from_rec709
from rawnerf.rawio import Metadata, atomic_output, bin_bayer, read_raw, write_dng

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "sony_ilce7rm3.arw"
LIBRAW_ARGS = dict(half_size=True, use_camera_wb=True, no_auto_bright=True, gamma=(2.4, 12.92), output_bps=16)
#: A fixed, plausible variation turning the D65 ColorMatrix into one for illuminant A.
_A_FROM_D65 = np.array([[1.06, 0.03, -0.02], [0.02, 0.96, 0.015], [-0.03, 0.05, 1.12]])
#: How the synthetic ForwardMatrices deviate from the ColorMatrix-consistent ones (a different fit).
_FM_TWEAK = np.array([[1.0, 0.02, -0.01], [-0.01, 1.0, 0.012], [0.01, -0.03, 1.0]])


def libraw_develop(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """LibRaw's half-size sRGB develop, (H, W, 3) uint16, and the rgb_cam matrix it used."""
    with rawpy.imread(str(path)) as r:
        image = r.postprocess(**LIBRAW_ARGS)
        rgb_cam = np.array(r.color_matrix, dtype=np.float64)[:, :3]
        if not np.any(rgb_cam):
            rgb_cam = rgb_cam_from_table(np.array(r.rgb_xyz_matrix, dtype=np.float64)[:3])
    return image, rgb_cam


def rgb_cam_from_table(cam_xyz: np.ndarray) -> np.ndarray:
    """dcraw's camera -> sRGB matrix from an XYZ -> camera table matrix.

    The rows of ``cam_xyz . xyz_from_rgb`` are scaled to sum to 1 (white balance
    happens before it, in camera space), then the matrix is inverted.
    """
    colour = load_colour()
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    xyz_from_rgb = np.asarray(colour.normalised_primary_matrix(srgb.primaries, srgb.whitepoint), dtype=np.float64)
    cam_rgb = cam_xyz @ xyz_from_rgb
    cam_rgb /= cam_rgb.sum(axis=1, keepdims=True)
    return np.linalg.inv(cam_rgb)


def develop_codes(path: Path, colour_tx: Any = None) -> np.ndarray:
    """Our half-size develop of ``path`` as LibRaw is asked for it: as-shot white, no auto-exposure, 16 bit."""
    raw = read_raw(path)
    rgb, saturated = bin_bayer(raw)
    params = DevelopParams(auto_exposure_percentile=None)
    plan = plan_develop(rgb, raw.metadata, params, saturated=saturated, colour=colour_tx, source=str(path))
    return develop_display_codes(rgb, plan, 16, saturated)


def develop_codes_with_libraw_clipping(path: Path, colour_tx: Any) -> np.ndarray:
    """:func:`develop_codes` with LibRaw's two clips imitated (a diagnostic, not a mode of the library).

    Camera values below black are set to 0 first, and every pixel with a
    white-balanced channel above 1 is treated as saturated (so all of them are
    clipped, as LibRaw's highlight mode 0 does).
    """
    raw = read_raw(path)
    rgb, saturated = bin_bayer(raw)
    rgb = np.maximum(rgb, np.float32(0.0))
    saturated = saturated | (np.max(rgb * colour_tx.wb_gains, axis=-1) > 1.0)
    params = DevelopParams(auto_exposure_percentile=None)
    plan = plan_develop(rgb, raw.metadata, params, saturated=saturated, colour=colour_tx, source=str(path))
    return develop_display_codes(rgb, plan, 16, saturated)


def lab_of_codes(codes: np.ndarray) -> np.ndarray:
    colour = load_colour()
    linear = srgb_to_linear(codes.astype(np.float32) / np.float32(65535)).astype(np.float64)
    return colour.XYZ_to_Lab(colour.RGB_to_XYZ(linear, "sRGB"), np.array(D65_XY))


def agreement(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Mean and p95 CIEDE2000 and PSNR (dB, sRGB in [0, 1]) between two uint16 sRGB images."""
    colour = load_colour()
    de = colour.delta_E(lab_of_codes(a), lab_of_codes(b), method="CIE 2000")
    mse = float(np.mean((a.astype(np.float64) / 65535 - b.astype(np.float64) / 65535) ** 2))
    return {
        "mean_dE2000": float(np.mean(de)),
        "p95_dE2000": float(np.percentile(de, 95)),
        "max_dE2000": float(np.max(de)),
        "psnr_db": float(10 * np.log10(1.0 / max(mse, 1e-20))),
    }


def _consistent_forward_matrix(color_matrix: np.ndarray, illuminant_xy: np.ndarray) -> np.ndarray:
    """The ForwardMatrix that agrees with ``color_matrix`` at its own illuminant (before the tweak)."""
    from rawnerf.isp.colour_dng import D50_XY, bradford

    xyz_white = np.array([illuminant_xy[0] / illuminant_xy[1], 1.0, (1 - illuminant_xy.sum()) / illuminant_xy[1]])
    neutral = color_matrix @ xyz_white
    return bradford(illuminant_xy, D50_XY) @ np.linalg.inv(color_matrix) @ np.diag(neutral)


def synthetic_metadata(cm65: np.ndarray) -> dict[str, Metadata]:
    """The three synthetic cameras and whites (see the module docstring)."""
    colour = load_colour()
    cm_a = cm65 @ _A_FROM_D65
    base = dict(make="rawnerf", model="bench", matrix_source="dng", is_dng=True, iso=100.0, exposure_time_s=0.01)
    single = Metadata(color_matrix_1=cm65.astype(np.float32), calibration_illuminant_1=21, **base)
    dual = Metadata(
        color_matrix_1=cm_a.astype(np.float32),
        calibration_illuminant_1=17,
        color_matrix_2=cm65.astype(np.float32),
        calibration_illuminant_2=21,
        **base,
    )
    xy_3200 = np.asarray(colour.CCT_to_xy(3200, method="Kang 2002"), dtype=np.float64)
    xy_a = np.asarray(colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["A"], dtype=np.float64)
    fm1 = _consistent_forward_matrix(cm_a, xy_a) @ _FM_TWEAK
    fm2 = _consistent_forward_matrix(cm65, np.array(D65_XY)) @ _FM_TWEAK.T
    forward = Metadata(
        color_matrix_1=cm_a.astype(np.float32),
        calibration_illuminant_1=17,
        color_matrix_2=cm65.astype(np.float32),
        calibration_illuminant_2=21,
        forward_matrix_1=fm1.astype(np.float32),
        forward_matrix_2=fm2.astype(np.float32),
        **base,
    )
    xy_5500 = np.asarray(colour.temperature.CCT_to_xy_CIE_D(5500), dtype=np.float64)

    def with_white(meta: Metadata, xy: np.ndarray) -> Metadata:
        neutral = neutral_from_white_xy(profile_from_metadata(meta), xy)
        return dataclasses.replace(meta, as_shot_neutral=neutral.astype(np.float32))

    return {
        "syn-d65": with_white(single, np.array(D65_XY)),
        "syn-dual-3200K": with_white(dual, xy_3200),
        "syn-forward-5500K": with_white(forward, xy_5500),
    }


def agreement_rows(arw: Path, workdir: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    cm65 = np.asarray(read_raw(arw).metadata.color_matrix_1, dtype=np.float64)
    chart = colour_chart(192, 288)
    cases: list[tuple[str, Path, np.ndarray | None]] = [("sony-arw", arw, None)]
    for name, meta in synthetic_metadata(cm65).items():
        path = workdir / f"{name}.dng"
        write_dng(path, raw_from_rec709(chart, meta))
        truth = np.floor(np.clip(np.asarray(srgb_code_of(chart)), 0, 65535)).astype(np.uint16)
        cases.append((name, path, truth))
    for name, path, truth in cases:
        reference, rgb_cam = libraw_develop(path)
        meta = read_raw(path).metadata
        same_matrix = colour_transform_from_matrix(rgb_cam, meta.as_shot_neutral, white_balance="as-shot")
        ours_libraw = develop_codes(path, same_matrix)
        ours_dng = develop_codes(path, None)
        row: dict[str, Any] = {
            "case": name,
            "libraw_matrix_vs_libraw": agreement(ours_libraw, reference),
            "libraw_matrix_and_clipping_vs_libraw": agreement(
                develop_codes_with_libraw_clipping(path, same_matrix), reference
            ),
            "dng_vs_libraw": agreement(ours_dng, reference),
        }
        if truth is not None:
            row["dng_vs_truth"] = agreement(ours_dng, truth)
            row["libraw_vs_truth"] = agreement(reference, truth)
        rows.append(row)
    return rows


def srgb_code_of(linear: np.ndarray) -> np.ndarray:
    """16-bit sRGB codes of a linear Rec.709 image, rounded (the ground truth of a chart)."""
    from rawnerf.isp import linear_to_srgb, quantize

    return quantize(linear_to_srgb(np.clip(linear, 0, 1).astype(np.float32)), 16)


def speed(path: Path, workdir: Path) -> dict[str, dict[str, float]]:
    params = DevelopParams()
    options8, options16 = OutputOptions(png_bits=8), OutputOptions(png_bits=16)

    def libraw_file() -> None:
        with rawpy.imread(str(path)) as r:
            r.postprocess(**LIBRAW_ARGS)

    def ours_file() -> None:
        raw = read_raw(path)
        rgb, sat = bin_bayer(raw)
        develop_display_codes(rgb, plan_develop(rgb, raw.metadata, params, saturated=sat), 16, sat)

    def ours_png(options: OutputOptions, name: str):
        def run() -> None:
            raw = read_raw(path)
            rgb, sat = bin_bayer(raw)
            plan = plan_develop(rgb, raw.metadata, params, saturated=sat)
            orientation = raw.metadata.orientation
            write_developed(workdir / name, rgb, plan, saturated=sat, options=options, orientation=orientation)

        return run

    unpacked = rawpy.imread(str(path))
    unpacked.unpack()
    decoded = read_raw(path)

    def libraw_develop_only() -> None:
        unpacked.postprocess(**LIBRAW_ARGS)

    def ours_develop_only() -> None:
        rgb, sat = bin_bayer(decoded)
        develop_display_codes(rgb, plan_develop(rgb, decoded.metadata, params, saturated=sat), 16, sat)

    try:
        return time_wall_and_cpu(
            {
                "libraw file -> uint16": libraw_file,
                "rawnerf file -> uint16": ours_file,
                "libraw postprocess only": libraw_develop_only,
                "rawnerf bin+develop only": ours_develop_only,
                "rawnerf file -> PNG 8-bit": ours_png(options8, "a8.png"),
                "rawnerf file -> PNG 16-bit": ours_png(options16, "a16.png"),
            },
            rounds=7,
        )
    finally:
        unpacked.close()


def stages(path: Path, workdir: Path, rounds: int = 7) -> dict[str, Any]:
    """Seconds of each stage of one file's develop to an 8-bit PNG (see the module docstring), and the PNG sizes."""
    params = DevelopParams()
    loaded = load_input(path, "raw")
    plan = plan_develop(loaded.rgb, loaded.metadata, params, saturated=loaded.saturated, source=str(path))
    codes = np.ascontiguousarray(orient(develop_display_codes(loaded.rgb, plan, 8, loaded.saturated), loaded.orientation))
    encoded = {c: encode_png(codes, compression=c) for c in ("huffman", "none")}
    config = DevelopConfig(inputs=(path,), output=workdir / "job.png")
    job, (job_params, job_options) = plan_jobs(config)[0], params_from_config(config)

    def develop() -> None:
        p = plan_develop(loaded.rgb, loaded.metadata, params, saturated=loaded.saturated, source=str(path))
        orient(develop_display_codes(loaded.rgb, p, 8, loaded.saturated), loaded.orientation)

    def write(data: bytes) -> None:
        with atomic_output(workdir / "stage.png") as tmp:
            tmp.write_bytes(data)

    variants = {
        "decode (read_raw + bin)": lambda: load_input(path, "raw"),
        "develop (plan + codes + orient)": develop,
        "encode PNG huffman": lambda: encode_png(codes, compression="huffman"),
        "encode PNG none": lambda: encode_png(codes, compression="none"),
        "write huffman": lambda: write(encoded["huffman"]),
        "write none": lambda: write(encoded["none"]),
        "whole job (develop_file)": lambda: develop_file(job, job_params, job_options),
    }
    times = time_wall_and_cpu(variants, rounds=rounds)
    return {"seconds": times, "png_bytes": {c: len(b) for c, b in encoded.items()}}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _read_png(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    pixels = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, spec.format))
    inp.close()
    return pixels.reshape(spec.height, spec.width, spec.nchannels)


_RAWPY_LOOP = """
import sys, rawpy
for p in sys.argv[1:]:
    with rawpy.imread(p) as r:
        r.postprocess(half_size=True)
"""


def folder(path: Path, workdir: Path, copies: int, rounds: int) -> dict[str, Any]:
    """Files per second on ``copies`` copies of ``path`` for each variant (see the module docstring)."""
    shots = workdir / "shots"
    shots.mkdir()
    files = [str(shutil.copyfile(path, shots / f"shot{k:02d}{path.suffix.lower()}")) for k in range(copies)]
    develop = [str(Path(sys.executable).parent / "rawnerf-develop"), *files, "-o"]
    variants = {
        "rawpy postprocess loop (writes nothing)": lambda out: [sys.executable, "-c", _RAWPY_LOOP, *files],
        "rawnerf-develop --workers 1": lambda out: [*develop, str(out), "--workers", "1"],
        "rawnerf-develop --workers 2": lambda out: [*develop, str(out), "--workers", "2"],
        "rawnerf-develop --workers 1 --png-compression none": lambda out: [*develop, str(out), "--workers", "1",
                                                                           "--png-compression", "none"],
        "rawnerf-develop --workers 2 --png-compression none": lambda out: [*develop, str(out), "--workers", "2",
                                                                           "--png-compression", "none"],
    }  # fmt: skip
    wall: dict[str, list[float]] = {name: [] for name in variants}
    cpu: dict[str, list[float]] = {name: [] for name in variants}
    loads: list[float] = []
    hashes: dict[str, dict[str, str]] = {}
    outs = {name: workdir / f"out{k}" for k, name in enumerate(variants)}
    for r in range(rounds):
        for name, command in variants.items():
            out = outs[name]
            shutil.rmtree(out, ignore_errors=True)
            loads.append(os.getloadavg()[0])
            before = os.times()
            t0 = time.perf_counter()
            subprocess.run(command(out), check=True, capture_output=True, env=dict(os.environ, COLUMNS="200"))
            wall[name].append(time.perf_counter() - t0)
            after = os.times()
            cpu[name].append(after.children_user + after.children_system - before.children_user - before.children_system)
            if r == 0 and out.is_dir():
                hashes[name] = {p.name: _sha256(p) for p in sorted(out.iterdir())}
    for name in variants:
        if "--workers 2" in name:
            same = hashes[name] == hashes[name.replace("--workers 2", "--workers 1")]
            assert same and len(hashes[name]) == copies, f"{name}: outputs differ from --workers 1"
    # The written pixels are the library's develop (what the agreement rows measure).
    loaded = load_input(path, "raw")
    plan = plan_develop(loaded.rgb, loaded.metadata, DevelopParams(), saturated=loaded.saturated)
    codes = orient(develop_display_codes(loaded.rgb, plan, 8, loaded.saturated), loaded.orientation)
    first = f"{Path(files[0]).stem}.png"
    written = _read_png(outs["rawnerf-develop --workers 2"] / first)
    stored = _read_png(outs["rawnerf-develop --workers 2 --png-compression none"] / first)
    same_pixels = bool(np.array_equal(written, codes) and np.array_equal(stored, codes))
    base = statistics.median(wall["rawnerf-develop --workers 1"])
    rows = {
        name: {
            "median_s": statistics.median(wall[name]),
            "min_s": min(wall[name]),
            "max_s": max(wall[name]),
            "median_cpu_s": statistics.median(cpu[name]),
            "files_per_s": copies / statistics.median(wall[name]),
            "speedup_vs_workers_1": base / statistics.median(wall[name]),
            "rounds": rounds,
        }
        for name in variants
    }
    return {"copies": copies, "variants": rows, "outputs_identical_across_workers": True,
            "written_pixels_equal_library_develop": same_pixels, "load_average_1min": loads}  # fmt: skip


def time_wall_and_cpu(variants: dict[str, Any], rounds: int = 7, warmup: int = 1) -> dict[str, dict[str, float]]:
    """Like ``common.time_interleaved``, also recording process CPU seconds (all threads).

    On this shared 2-core machine the wall time depends on what else runs; CPU time
    says how much work a variant is, and wall / CPU how well it uses the cores.
    """
    wall: dict[str, list[float]] = {name: [] for name in variants}
    cpu: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(warmup + rounds):
        for name, fn in variants.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            if r >= warmup:
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
    return {
        name: {
            "median_s": statistics.median(wall[name]),
            "min_s": min(wall[name]),
            "max_s": max(wall[name]),
            "median_cpu_s": statistics.median(cpu[name]),
            "rounds": rounds,
        }
        for name in variants
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.develop", description=__doc__.split("\n")[0])
    parser.add_argument("file", nargs="?", type=Path, default=DEFAULT, help="a raw file (default: the shared ARW)")
    parser.add_argument("--copies", type=int, default=8, help="copies of the file in the folder benchmark")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the folder benchmark")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message=".*Matplotlib.*")
    path = args.file
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        times = speed(path, work)
        per_stage = stages(path, work)
        throughput = folder(path, work, args.copies, args.rounds)
        rows = agreement_rows(path, work)
    with rawpy.imread(str(path)) as r:
        megapixels = r.sizes.iheight * r.sizes.iwidth / 4e6
    speed_rows = [
        [name, t["median_s"], t["min_s"], t["median_cpu_s"], megapixels / t["median_s"], megapixels / t["min_s"]]
        for name, t in times.items()
    ]
    load = os.getloadavg()[0]
    rounds = next(iter(times.values()))["rounds"]
    print_table(
        f"speed: {path.name}, {megapixels:.2f} Mpix output, median of {rounds} (load average {load:.1f})",
        ["variant", "median s", "min s", "cpu s", "Mpix/s", "best Mpix/s"],
        speed_rows,
    )
    def ratio(key: str, a: str, b: str) -> float:
        return times[a][key] / times[b][key]

    ratios = {
        f"{what}_{key}": ratio(key, *pair)
        for what, pair in (
            ("file_to_array", ("libraw file -> uint16", "rawnerf file -> uint16")),
            ("develop_only", ("libraw postprocess only", "rawnerf bin+develop only")),
        )
        for key in ("median_s", "min_s", "median_cpu_s")
    }
    print(
        "\nspeed-up vs LibRaw (target x2), wall median / wall best / CPU: "
        f"file -> array x{ratios['file_to_array_median_s']:.2f} / x{ratios['file_to_array_min_s']:.2f} / "
        f"x{ratios['file_to_array_median_cpu_s']:.2f}; develop alone x{ratios['develop_only_median_s']:.2f} / "
        f"x{ratios['develop_only_min_s']:.2f} / x{ratios['develop_only_median_cpu_s']:.2f}"
    )
    table = []
    for row in rows:
        for key in (
            "libraw_matrix_vs_libraw",
            "libraw_matrix_and_clipping_vs_libraw",
            "dng_vs_libraw",
            "dng_vs_truth",
            "libraw_vs_truth",
        ):
            if key in row:
                m = row[key]
                table.append([row["case"], key, m["mean_dE2000"], m["p95_dE2000"], m["max_dE2000"], m["psnr_db"]])
    header = ["case", "comparison", "mean dE00", "p95 dE00", "max dE00", "PSNR dB"]
    print_table("agreement (sRGB 16-bit, half size)", header, table)
    job_s = per_stage["seconds"]["whole job (develop_file)"]["median_s"]
    stage_rows = [
        [name, t["median_s"] * 1e3, t["median_cpu_s"] * 1e3, 100 * t["median_s"] / job_s]
        for name, t in per_stage["seconds"].items()
    ]
    print_table(
        f"stages of one file to an 8-bit PNG, median of {next(iter(per_stage['seconds'].values()))['rounds']} "
        f"(PNG huffman {per_stage['png_bytes']['huffman'] / 1e6:.2f} MB, none {per_stage['png_bytes']['none'] / 1e6:.2f} MB)",
        ["stage", "median ms", "cpu ms", "% of the job"],
        stage_rows,
    )
    loads = throughput["load_average_1min"]
    print_table(
        f"a folder: {throughput['copies']} copies, each variant a fresh process, median of {args.rounds} interleaved "
        f"rounds (load average {min(loads):.1f}-{max(loads):.1f})",
        ["variant", "median s", "min s", "cpu s", "cores busy", "files/s", "x --workers 1"],
        [[name, t["median_s"], t["min_s"], t["median_cpu_s"], t["median_cpu_s"] / t["median_s"], t["files_per_s"],
          t["speedup_vs_workers_1"]] for name, t in throughput["variants"].items()],
    )  # fmt: skip
    print(f"outputs byte-identical across --workers: {throughput['outputs_identical_across_workers']}; "
          f"written pixels equal the library's develop: {throughput['written_pixels_equal_library_develop']}")
    write_json(
        "develop",
        {
            "file": str(path),
            "output_megapixels": megapixels,
            "libraw_args": {k: list(v) if isinstance(v, tuple) else v for k, v in LIBRAW_ARGS.items()},
            "speed": {name: {**t, "mpix_per_s": megapixels / t["median_s"]} for name, t in times.items()},
            "load_average_1min": load,
            "speedups": ratios,
            "stages": per_stage,
            "folder": throughput,
            "agreement": rows,
        },
    )


if __name__ == "__main__":
    main()
