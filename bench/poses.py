"""Benchmark: SfM pose accuracy on synthetic captures, and SfM on dark frames.

Captures come from :mod:`rawnerf.synth` (simulated in memory: raw mosaics with
sensor noise and the exact camera poses), at the presets' own size (512x384
mosaics, 256x192 binned). Every frame goes through the ingest route: raw mosaic
-> ``bin_bayer`` -> :func:`rawnerf.poses.proxy_from_raw` -> PNG ->
:func:`rawnerf.poses.solve_poses`.

1. Pose accuracy, for the forward-facing preset ("transients" without its
   transient bars: the room by day) and the "orbit" preset (360 degrees around a
   tabletop): rotation error (degrees) and camera-centre error after a
   similarity alignment, the latter as a fraction of the rig size (largest distance between
   two true camera centres), median and max; plus the focal-length error and the
   detected rig kind.
2. Dark frames: every fourth frame (a quarter) under-exposed by 6 and by 8 stops
   (shutter / 64, / 256, same ISO: a real under-exposure, with its noise). SfM on
   raw-derived proxies vs on a fixed-exposure develop (what a camera JPEG does:
   one gain for all frames, no denoising). Reported: % of normal frames posed
   (target: at least 90 %), dark frames posed (and how many of those SfM flags as
   weakly posed) / reported as dropped, and the pose errors of all posed frames.

Alignment for the errors: see :mod:`rawnerf.poses.evaluate` (robust mean rotation
offset, then least-squares scale and translation of the centres).

Run: ``.venv/bin/python -m bench.poses`` (about 2-4 minutes on 2 cores).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from .common import print_table, write_json

from rawnerf.poses import (
    CameraPoses,
    Intrinsics,
    SfmConfig,
    classify_rig,
    compare_poses,
    proxy_from_raw,
    solve_poses,
    white_balance_gains,
    write_proxy,
)
from rawnerf.rawio import RawnerfError, bin_bayer
from rawnerf.synth.camera import focal_length_mm, frame_metadata, raw_image_from_dn
from rawnerf.synth.capture import plan_capture, simulate_frame
from rawnerf.synth.geometry import binned_camera
from rawnerf.synth.presets import preset_by_name

SEED = 0
DARK_EVERY = 4  # a quarter of the frames


def presets() -> dict[str, Any]:
    return {
        "forward-facing": dataclasses.replace(preset_by_name("transients"), transients=0),
        "orbit": preset_by_name("orbit"),
    }


def simulate(preset: Any, dark_stops: float) -> tuple[list[Any], CameraPoses, set[str]]:
    """RawImages of every train frame (every 4th darkened by ``dark_stops``), the true poses, the dark names."""
    plan = plan_capture(preset, SEED)
    frames, dark = [], set()
    for frame in plan.frames:
        if dark_stops and frame.index % DARK_EVERY == DARK_EVERY - 1:
            shutter = frame.exposure.shutter_s * 2.0**-dark_stops
            frame = dataclasses.replace(frame, exposure=dataclasses.replace(frame.exposure, shutter_s=shutter))
            dark.add(frame.name)
        frames.append(frame)
    sensor = preset.sensor

    def one(frame: Any) -> Any:
        dn = simulate_frame(plan, frame).dn
        meta = frame_metadata(sensor, frame.exposure, focal_length_mm(sensor, frame.camera.fx, frame.camera.width),
                              (frame.camera.width, frame.camera.height))
        return raw_image_from_dn(dn, sensor, meta)

    with ThreadPoolExecutor(2) as pool:
        raws = list(pool.map(one, frames))
    cam = binned_camera(plan.frames[0].camera)
    k = Intrinsics(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    truth = CameraPoses(
        tuple(f.name for f in plan.frames),
        np.stack([f.camera.world_from_cam for f in plan.frames]),
        (k,) * len(plan.frames),
    )
    return raws, truth, dark


def fixed_develop(raws: list[Any], normal_index: int) -> list[np.ndarray]:
    """Camera-JPEG-like 8-bit images: as-shot white balance, one gain for all frames, sRGB-ish gamma."""
    gains = white_balance_gains(raws[0].metadata.as_shot_neutral)
    reference, _ = bin_bayer(raws[normal_index])
    exposure = 0.18 / max(float(np.mean(np.clip(reference * gains, 0, 1))), 1e-6)
    out = []
    for raw in raws:
        rgb, _ = bin_bayer(raw)
        x = np.clip(rgb * gains * np.float32(exposure), 0, 1)
        out.append(np.round(255 * x ** np.float32(1 / 2.2)).astype(np.uint8))
    return out


def run_sfm(images: list[np.ndarray], names: tuple[str, ...], root: Path, label: str) -> tuple[Any, float]:
    paths = []
    for name, image in zip(names, images):
        path = root / label / f"{name}.png"
        write_proxy(path, image)
        paths.append((name, path))
    t0 = time.perf_counter()
    try:
        result = solve_poses(paths, root / f"{label}-work", SfmConfig(seed=SEED))
    except RawnerfError as err:
        return err, time.perf_counter() - t0
    return result, time.perf_counter() - t0


def accuracy_row(name: str, result: Any, truth: CameraPoses, seconds: float) -> dict[str, Any]:
    errors = compare_poses(result.poses, truth)
    fx = result.poses.intrinsics[0].fx
    return {
        "capture": name,
        "views": len(truth),
        "posed": len(result.registered),
        "rig": classify_rig(result.poses.world_from_cam),
        **errors.summary(),
        "focal_error_frac": abs(fx - truth.intrinsics[0].fx) / truth.intrinsics[0].fx,
        "reprojection_px": result.mean_reprojection_px,
        "mapper": result.mapper,
        "sfm_s": seconds,
    }


def _max_over(names: tuple[str, ...], values: np.ndarray, subset: set[str]) -> float:
    return float(max((v for n, v in zip(names, values) if n in subset), default=0.0))


def dark_row(result: Any, truth: CameraPoses, dark: set[str], seconds: float) -> dict[str, Any]:
    """What happened to the normal and the dark frames of one run."""
    normal = [n for n in truth.names if n not in dark]
    if isinstance(result, RawnerfError):
        return {"normal_posed_pct": 0.0, "dark_posed": 0, "dark_reported": 0, "error": str(result)}
    posed = set(result.registered)
    errors = compare_poses(result.poses, truth)
    return {
        "normal_posed_pct": 100.0 * len(posed & set(normal)) / len(normal),
        "dark_posed": len(posed & dark),
        "dark_weakly_posed": sorted(set(result.weakly_posed) & dark),
        "dark_reported": sum(1 for n in dark if n in result.dropped),
        "dark_unaccounted": sum(1 for n in dark if n not in posed and n not in result.dropped),
        "rotation_max_deg": float(errors.rotation_deg.max()),
        "centre_max_frac": float(errors.centre_error.max()),
        "dark_rotation_max_deg": _max_over(errors.names, errors.rotation_deg, dark),
        "dark_centre_max_frac": _max_over(errors.names, errors.centre_error, dark),
        "dropped": dict(result.dropped),
        "sfm_s": seconds,
    }


@dataclasses.dataclass(frozen=True)
class Args:
    """SfM pose accuracy and dark-frame tolerance on the synthetic captures (no options: the captures are fixed)."""


def main(args: Args) -> None:
    del args
    rows_accuracy: list[dict[str, Any]] = []
    rows_dark: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rawnerf-bench-poses-") as tmp:
        root = Path(tmp)
        for preset_label, preset in presets().items():
            raws, truth, _ = simulate(preset, 0.0)
            result, seconds = run_sfm([proxy_from_raw(r) for r in raws], truth.names, root, f"{preset_label}-normal")
            if isinstance(result, RawnerfError):
                rows_accuracy.append({"capture": preset_label, "views": len(truth), "posed": 0, "error": str(result)})
            else:
                rows_accuracy.append(accuracy_row(preset_label, result, truth, seconds))
            for stops in (6.0, 8.0):
                raws, truth, dark = simulate(preset, stops)
                normal_index = next(i for i, n in enumerate(truth.names) if n not in dark)
                variants = {
                    "raw proxies": [proxy_from_raw(r) for r in raws],
                    "fixed develop": fixed_develop(raws, normal_index),
                }
                for images_label, images in variants.items():
                    label = f"{preset_label}-{stops:g}-{images_label.replace(' ', '_')}"
                    result, seconds = run_sfm(images, truth.names, root, label)
                    row = {"capture": preset_label, "dark_stops": stops, "images": images_label,
                           "normal_frames": len(truth) - len(dark), "dark_frames": len(dark)}  # fmt: skip
                    rows_dark.append({**row, **dark_row(result, truth, dark, seconds)})
                    print(f"  {label}: done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    print_table(
        "SfM pose accuracy on synthetic captures (proxies from raw, 256x192 binned, SIMPLE_PINHOLE)",
        ["capture", "posed", "rig", "rot med deg", "rot max deg", "centre med", "centre max", "focal err",
         "reproj px", "mapper", "SfM s"],
        [
            [r["capture"], f"{r['posed']}/{r['views']}", r.get("rig", "-"), r.get("rotation_median_deg", "-"),
             r.get("rotation_max_deg", "-"), r.get("centre_median_frac", "-"), r.get("centre_max_frac", "-"),
             r.get("focal_error_frac", "-"), r.get("reprojection_px", "-"), r.get("mapper", "-"), r.get("sfm_s", "-")]
            for r in rows_accuracy
        ],
    )  # fmt: skip
    print("centre errors are fractions of the rig size (largest distance between two true camera centres)")
    print_table(
        f"Dark frames: every {DARK_EVERY}th frame under-exposed "
        "(target: >= 90 % of normal frames posed; dark ones posed or reported)",
        ["capture", "stops", "images", "normal posed %", "dark posed", "weak", "dark reported", "dark lost",
         "rot max deg", "dark rot max", "centre max", "dark centre max", "SfM s"],
        [
            [r["capture"], r["dark_stops"], r["images"], r["normal_posed_pct"], f"{r['dark_posed']}/{r['dark_frames']}",
             len(r.get("dark_weakly_posed", [])), r["dark_reported"], r.get("dark_unaccounted", "-"),
             r.get("rotation_max_deg", "-"), r.get("dark_rotation_max_deg", "-"), r.get("centre_max_frac", "-"),
             r.get("dark_centre_max_frac", "-"), r.get("sfm_s", "-")]
            for r in rows_dark
        ],
    )  # fmt: skip
    total = time.perf_counter() - t_start
    print(f"\ntotal {total:.0f} s")
    write_json("poses", {"seed": SEED, "accuracy": rows_accuracy, "dark_frames": rows_dark, "total_s": total})


if __name__ == "__main__":
    main(tyro.cli(Args))
