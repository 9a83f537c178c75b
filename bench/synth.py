"""Benchmark: a whole synthetic capture, 40 views at 512x384, per preset.

Target (issue 4): 40 views of a 512x384 mosaic in under a minute on the 2-core
machine, including the DNG, preview and ground-truth writes. Each preset is run
``rounds`` times, interleaved, after a small warm-up capture (lazy imports); the
median is reported. A second table breaks one view down into its stages.

Run: ``.venv/bin/python -m bench.synth [--rounds 3] [--presets dark-room orbit]``
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import tyro

from .common import print_table, time_interleaved, write_json
from rawnerf.rawio import write_dng, write_exr
from rawnerf.synth import make_capture, make_scene, plan_capture, preset_by_name
from rawnerf.synth.camera import digitise, exposure_scale, frame_metadata, mosaic_from_radiance, raw_image_from_dn
from rawnerf.synth.geometry import binned_camera
from rawnerf.synth.preview import preview_from_dn, write_jpeg
from rawnerf.synth.render import render_geometry, render_radiance

TARGET_S = 60.0


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    rounds: int = 3
    """Timed captures per preset (median reported)."""
    presets: tuple[str, ...] = ("dark-room", "hdr-bracket", "orbit", "transients")
    views: int = 40
    width: int = 512
    height: int = 384
    threads: int = 0
    """Views simulated in parallel; 0: the library's default."""


def _stage_times(name: str, width: int, height: int, repeats: int = 5) -> dict[str, float]:
    """Median seconds of each stage of one view (single thread)."""
    t0 = time.perf_counter()
    make_scene(preset_by_name(name).scene)
    scene_s = time.perf_counter() - t0
    preset = dataclasses.replace(preset_by_name(name), views=repeats, width=width, height=height, test_views=0)
    plan = plan_capture(preset, seed=0)
    sensor = preset.sensor
    samples: dict[str, list[float]] = {}
    out = Path(tempfile.mkdtemp(prefix="bench-synth-stage-"))
    try:
        for frame in plan.frames:
            marks = [time.perf_counter()]
            radiance = render_radiance(plan.scene, frame.camera)
            marks.append(time.perf_counter())
            geo = render_geometry(plan.scene, binned_camera(frame.camera))
            marks.append(time.perf_counter())
            signal = mosaic_from_radiance(radiance, sensor, [exposure_scale(sensor, frame.exposure)] * 3)
            dn = digitise(signal, sensor, frame.exposure.iso, np.random.default_rng(0))
            marks.append(time.perf_counter())
            write_dng(out / "f.dng", raw_image_from_dn(dn, sensor, frame_metadata(sensor, frame.exposure, 35.0)))
            marks.append(time.perf_counter())
            write_jpeg(out / "f.jpg", preview_from_dn(dn, sensor, frame.exposure.iso))
            marks.append(time.perf_counter())
            for k in range(2):
                write_exr(out / f"rgb{k}.exr", radiance[::2, ::2], pixel_type="float")
                write_exr(out / f"depth{k}.exr", geo.z[..., None], pixel_type="float")
            marks.append(time.perf_counter())
            stages = ("render radiance", "render depth+ids", "expose+noise", "write DNG", "preview JPEG", "write 4 EXR")
            for stage, a, b in zip(stages, marks[:-1], marks[1:], strict=True):
                samples.setdefault(stage, []).append(b - a)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    result = {stage: float(np.median(v)) for stage, v in samples.items()}
    result["scene build (once)"] = scene_s
    return result


def main(config: BenchConfig) -> None:
    root = Path(tempfile.mkdtemp(prefix="bench-synth-"))
    try:
        # Warm-up: lazy imports (scipy.ndimage, Pillow, OpenImageIO) and page cache.
        make_capture(
            root / "warm", dataclasses.replace(preset_by_name("orbit"), views=2, width=64, height=48, test_views=1)
        )

        def capture(name: str):
            preset = dataclasses.replace(
                preset_by_name(name), views=config.views, width=config.width, height=config.height
            )

            def run() -> None:
                out = root / name
                make_capture(out, preset, seed=0, overwrite=True, threads=config.threads or None)
                shutil.rmtree(out)

            return run

        times = time_interleaved({name: capture(name) for name in config.presets}, rounds=config.rounds, warmup=0)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    rows = []
    for name in config.presets:
        t = times[name]
        test_views = preset_by_name(name).test_views
        per_view = t["median_s"] / (config.views + test_views)
        rows.append(
            [name, config.views, test_views, t["median_s"], t["min_s"], t["max_s"], per_view, t["median_s"] < TARGET_S]
        )
    print_table(
        f"rawnerf-synth: {config.views} views at {config.width}x{config.height} (median of {config.rounds})",
        ["preset", "views", "test views", "median s", "min s", "max s", "s / view", f"< {TARGET_S:.0f} s"],
        rows,
    )
    stages = _stage_times(config.presets[0], config.width, config.height)
    print_table(
        f"one view of {config.presets[0]}, single thread (median of 5)",
        ["stage", "seconds"],
        [[k, v] for k, v in stages.items()],
    )
    write_json(
        "synth",
        {
            "target_s": TARGET_S,
            "views": config.views,
            "size": [config.width, config.height],
            "captures": times,
            "stages_s": {config.presets[0]: stages},
        },
    )


if __name__ == "__main__":
    main(tyro.cli(BenchConfig))
