"""Benchmark: training on a dark synthetic capture, the ``fast`` preset against the RawNeRF reference.

One run on this machine (issue 6's targets):

1. **Capture**: a ``dark-room`` capture from :mod:`rawnerf.synth` (ISO 12800, a few
   electrons a site), 24 views of a 512x384 mosaic (``--quick``: 12 views of
   256x192), ingested with its *true* poses and depth bounds (a ``transforms.json``
   beside the raws) so pose error does not confound the comparison of models; the
   full bench also trains fast once more on an SfM-posed ingest of the same raws. Every 8th frame is
   held out; its clean, noise-free binned raw (the synthetic ground truth) is the
   reference of every metric.
2. **fast**: :func:`rawnerf.nerf.training.loop.train` with ``RunConfig(preset="fast")``,
   checkpointing every few steps and keeping all of them. The PSNR-over-time curve
   is rendered *after* the run from the checkpoints, at the checkpoint's
   ``elapsed_s`` in ``log.jsonl``: that clock starts before the first step, so it
   includes the jit compilation and the checkpoint writes (both count against the
   fast preset) and excludes the evaluation. Final held-out metrics come from
   :func:`rawnerf.nerf.outputs.evaluate.evaluate_run` (full images).
3. **reference**: :mod:`bench.reference` (8x256 MLP, 64 + 64 samples by
   default, ``--reference-rays`` rays a step), trained by a loop here for the same
   training wall-clock as the fast run (its clock likewise includes its
   compilation; a probe of a few steps first sizes its lr schedule, uncounted),
   evaluated every ``--reference-eval-every-s`` seconds of training with the clock
   paused.
4. **Baselines** on the noisy held-out binned raws: the input itself, and
   scikit-image non-local means tuned by an oracle: ``h`` picked per view from a
   grid (multiples of the true RMS noise, noisy - clean) by the best PSNR against
   the clean truth, once on the linear raw and once on the developed sRGB image.

Metrics (see :mod:`rawnerf.nerf.outputs.metrics`): raw PSNR in linear space after a
per-channel affine fit; sRGB PSNR by the RawNeRF protocol (97th-percentile
exposure, 8-bit, 16-pixel border crop). A full-image render of the reference takes
minutes a view here, so the curves and the four-way table also use a fixed random
sample of ``--eval-pixels`` held-out pixels (inside the crop border), the same for
every method: raw PSNR after one affine fit over the sample, and sRGB PSNR of the
developed, quantised sample. The NLM-on-sRGB baseline is scored on developed
images directly (no linear estimate to fit).

Targets: fast trains at >= 20k rays/s; held-out raw PSNR beats the noisy input by
>= 10 dB and the NLM baseline by >= 2 dB; fast reaches the reference's best
(sampled) raw PSNR at least 100x sooner than the reference did.

Run: ``.venv/bin/python -m bench.train`` (about 15-20 minutes on 2 cores) or
``--quick`` (about 5). Writes ``bench/results/train.json`` (``train_quick.json``)
and the curves as ``train.png`` (``train_quick.png``).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
import tyro

from .common import RESULTS, print_table, write_json
from .scoring import (
    DARK,
    NLM_H_GRID,
    HeldOutSet,
    baselines,
    held_out_set,
    make_dataset,
    make_sample_renderer,
    sample_scores,
    time_to_reach,
)
from .scoring import exposed_sample as _exposed
from .scoring import log as _log
from rawnerf.dataset.format import load_dataset
from rawnerf.nerf.training.checkpoint import list_checkpoints, load_latest_checkpoint
from rawnerf.nerf.outputs.evaluate import evaluate_run
from rawnerf.nerf.training.step import init_state
from rawnerf.nerf.training.data import mean_radiance
from .reference import (
    ReferenceConfig,
    init_reference,
    make_reference_step,
    reference_config,
    render_reference_rays,
)
from rawnerf.nerf.model.render import render_rays
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.data import space_from_manifest, train_data
from rawnerf.nerf.training.loop import train
from rawnerf.rawio import atomic_output

TARGET_RAYS_PER_S = 20_000.0
TARGET_OVER_NOISY_DB = 10.0
TARGET_OVER_NLM_DB = 2.0
TARGET_SPEEDUP = 100.0


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    quick: bool = False
    """Small capture and short runs (about 5 minutes in all)."""
    views: int | None = None
    """Raw frames in the capture (default 24; quick 12)."""
    width: int | None = None
    """Mosaic width (default 512; quick 256); the height is 3/4 of it."""
    fast_steps: int | None = None
    """Steps of the fast preset (default 1000; quick 250)."""
    reference_seconds: float | None = None
    """Training wall-clock of the reference; default: the fast run's."""
    reference_rays: int = 256
    """Rays per reference step (the paper: 16384, minutes a step here)."""
    reference_samples: tuple[int, int] = (64, 64)
    """Coarse and fine samples per ray of the reference (the paper: 128 128)."""
    reference_eval_every_s: float | None = None
    """Seconds of reference training between evaluations (default 60; quick 25)."""
    eval_pixels: int | None = None
    """Held-out pixels sampled for the curves (default 2048; quick 1024)."""
    nlm_h: tuple[float, ...] = NLM_H_GRID
    """NLM strengths tried, as multiples of the view's true RMS noise."""
    sfm_steps: int | None = None
    """Also ingest with SfM poses and train fast for this many steps (default: as many as
    the true-pose run; quick: 0, none)."""
    seed: int = 0
    workdir: Path | None = None
    """Keep the capture, datasets and runs here (default: a temporary folder, removed)."""


# --- the two models -----------------------------------------------------------------------------


def run_fast(dataset_dir: Path, run_dir: Path, steps: int, every: int, seed: int, held: HeldOutSet) -> dict[str, Any]:
    """Trains the fast preset, then scores every checkpoint at the sampled pixels (see the module docstring)."""
    _log(f"fast: {steps} steps, a checkpoint every {every}")
    run = RunConfig(preset="fast", steps=steps, seed=seed, log_every=every, checkpoint_every=every, keep_checkpoints=10**6)
    result = train(dataset_dir, run_dir, run)
    _log(f"fast: trained in {result.train_seconds:.1f} s; scoring {len(list_checkpoints(run_dir / 'checkpoints'))} checkpoints")
    dataset = load_dataset(dataset_dir)
    ref_group = dataset.manifest.exposure.reference_group
    num_groups = len(dataset.manifest.exposure.groups)
    model = result.model
    init_key = jax.random.split(jax.random.PRNGKey(seed))[0]  # as train() does
    data = train_data(dataset, dataset.indices("train"))
    render = make_sample_renderer(
        lambda p, o, d: render_rays(p, model.field, result.space, model.render, o, d, None)["rgb"], held, result.space.intrinsics, 4096,
        sites=model.sites,
    )
    start = init_state(init_key, model, num_groups, mean_radiance(data), data.num_frames)
    s0 = sample_scores(_exposed(render(start.params["field"]), held, np.asarray(start.params["calibration"]), ref_group), held)
    curve = [{"seconds": 0.0, "seconds_no_compile": 0.0, "step": 0, **s0}]
    elapsed = {h.step: h.elapsed_s for h in result.history}
    # The first log interval also holds the jit compilation: its excess over a typical interval.
    marks = [0.0] + [h.elapsed_s for h in result.history]
    intervals = np.diff(marks)
    compile_s = float(max(0.0, intervals[0] - np.median(intervals[1:]))) if len(intervals) > 1 else 0.0
    with tempfile.TemporaryDirectory(prefix="bench-ckpt-") as tmp:
        for path in list_checkpoints(run_dir / "checkpoints"):
            one = Path(tmp) / path.stem
            one.mkdir()
            for suffix in (".npz", ".json"):
                (one / path.with_suffix(suffix).name).symlink_to(path.with_suffix(suffix))
            loaded = load_latest_checkpoint(one, start)
            assert loaded is not None, path
            state, _, step = loaded
            rgb = _exposed(render(state.params["field"]), held, np.asarray(state.params["calibration"]), ref_group)
            t = float(elapsed[step])
            curve.append({"seconds": t, "seconds_no_compile": max(0.0, t - compile_s), "step": step, **sample_scores(rgb, held)})
    _log("fast: full-image evaluation of the held-out views")
    payload = evaluate_run(result)
    sheet = run_dir / "plots" / "contact_sheet.png"
    return {
        "steps": steps,
        "rays_per_step": model.rays_per_step,
        "train_seconds": result.train_seconds,
        "compile_seconds_estimate": compile_s,
        "rays_per_s_median": statistics.median(h.rays_per_s for h in result.history),
        "rays_per_s_overall": result.rays_per_s,
        "curve": curve,
        "final_sample": curve[-1],
        "held_out": payload["held_out"],
        "contact_sheet": sheet if sheet.is_file() else None,
    }


def run_reference(
    dataset_dir: Path, base: ReferenceConfig, budget_s: float, eval_every_s: float, seed: int, held: HeldOutSet
) -> dict[str, Any]:
    """Trains the reference for ``budget_s`` seconds of (timed) training, scoring it along the way."""
    dataset = load_dataset(dataset_dir)
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, dataset.indices("train"))
    ref_group = dataset.manifest.exposure.reference_group
    num_groups = len(dataset.manifest.exposure.groups)
    radiance = mean_radiance(data)
    init_key, step_key = jax.random.split(jax.random.PRNGKey(seed))
    # Probe: the lr schedule needs the step count that fits in the budget (not timed).
    probe_cfg = reference_config(1000, base)
    probe = make_reference_step(probe_cfg, space, ref_group)
    state = init_reference(init_key, probe_cfg, num_groups, radiance)
    state, m = probe(state, data, step_key)
    jax.block_until_ready(m["loss"])
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        state, m = probe(state, data, step_key)
        jax.block_until_ready(m["loss"])
        times.append(time.perf_counter() - t0)
    total = max(10, int(budget_s / min(times)))
    _log(f"reference: {min(times):.2f} s a step of {base.rays_per_step} rays; {total} steps fit in {budget_s:.0f} s")
    cfg = reference_config(total, base)
    step_fn = make_reference_step(cfg, space, ref_group)
    state = init_reference(init_key, cfg, num_groups, radiance)
    render = make_sample_renderer(
        lambda p, o, d: render_reference_rays(p, cfg, space, o, d, None)["fine"]["rgb"], held, space.intrinsics, 512
    )

    render_s: list[float] = []

    def score(s: Any) -> dict[str, float]:
        t0 = time.perf_counter()
        rgb = render(s.params["field"])
        render_s.append(time.perf_counter() - t0)
        return sample_scores(_exposed(rgb, held, np.asarray(s.params["calibration"]), ref_group), held)

    curve = [{"seconds": 0.0, "seconds_no_compile": 0.0, "step": 0, **score(state)}]
    clock, next_eval, step_s, done = 0.0, eval_every_s, [], 0
    # Until the budget is spent, even past ``total`` (then at the final lr) if steps ran faster than probed.
    while clock < budget_s:
        t0 = time.perf_counter()
        state, m = step_fn(state, data, step_key)
        jax.block_until_ready(m["loss"])
        dt = time.perf_counter() - t0
        clock += dt
        done += 1
        step_s.append(dt)
        if clock >= next_eval or clock >= budget_s:
            # The first step holds the compilation: its excess over a typical step.
            compile_s = max(0.0, step_s[0] - float(np.median(step_s[1:]))) if len(step_s) > 1 else 0.0
            point = {"seconds": clock, "seconds_no_compile": clock - compile_s, "step": done, "loss": float(m["loss"])}
            curve.append(point | score(state))
            _log(f"reference: step {done}/{total}, {clock:.0f} s, sampled raw PSNR {curve[-1]['raw_psnr']:.2f} dB")
            next_eval = clock + eval_every_s
    typical = float(np.median(step_s[1:] if len(step_s) > 1 else step_s))
    return {
        "config": dataclasses.asdict(cfg),
        "steps": done,
        "train_seconds": clock,
        "compile_seconds_estimate": max(0.0, step_s[0] - typical),
        "rays_per_s_median": cfg.rays_per_step / typical,
        "render_rays_per_s": len(held.view) / min(render_s[1:] or render_s),  # the first one compiles
        "curve": curve,
        "final_sample": curve[-1],
    }


def speedups(fast_curve: list[dict[str, Any]], ref_best: dict[str, Any]) -> dict[str, Any]:
    """Reference's time to its best over fast's time to the same PSNR, on both clocks."""
    out: dict[str, Any] = {}
    for clock in ("seconds", "seconds_no_compile"):
        reach = time_to_reach(fast_curve, ref_best["raw_psnr"], clock)
        out[clock] = {
            "fast_s": reach,
            "reference_s": ref_best[clock],
            **{
                f"ratio_{k}": (None if v is None else (float("inf") if v <= 0 else ref_best[clock] / v))
                for k, v in (("at_eval", reach["at_eval_s"]), ("interpolated", reach["interpolated_s"]))
            },
        }
    return out


def write_curves(path: Path, fast: dict[str, Any], ref: dict[str, Any], base: dict[str, Any], title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    for ax, key, label in ((axes[0], "raw_psnr", "raw PSNR"), (axes[1], "srgb_psnr", "sRGB PSNR")):
        for run, name, style in ((fast, "fast", "o-"), (ref, "reference", "s-")):
            pts = [p for p in run["curve"] if p["seconds"] > 0]
            ax.plot([p["seconds"] for p in pts], [p[key] for p in pts], style, ms=3, label=name)
        ax.axhline(base["noisy"]["sample"][key], color="grey", ls="--", label="noisy input")
        ax.axhline(base["nlm_raw"]["sample"][key], color="k", ls=":", label="NLM (raw, oracle h)")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.set_xlabel("training seconds (log)")
        ax.set_ylabel(f"held-out {label} vs clean (dB, sampled pixels)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


def main(cfg: BenchConfig) -> None:
    quick = cfg.quick
    views = cfg.views or (12 if quick else 24)
    width = cfg.width or (256 if quick else 512)
    fast_steps = cfg.fast_steps or (250 if quick else 1000)
    pixels = cfg.eval_pixels or (1024 if quick else 2048)
    eval_every_s = cfg.reference_eval_every_s or (25.0 if quick else 60.0)
    sfm_steps = cfg.sfm_steps if cfg.sfm_steps is not None else (0 if quick else fast_steps)
    name = "train_quick" if quick else "train"
    load = {"start": os.getloadavg()}
    t_bench = time.perf_counter()
    root = Path(cfg.workdir) if cfg.workdir else Path(tempfile.mkdtemp(prefix="bench-train-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        _log(f"capture: dark-room, {views} views of {width}x{width * 3 // 4} into {root}")
        dataset_dir, capture_s = make_dataset(root, views, width, cfg.seed, "file")
        dataset = load_dataset(dataset_dir)
        held = held_out_set(dataset, pixels, cfg.seed)
        _log(f"baselines on {len(held.indices)} held-out views")
        base = baselines(held, cfg.nlm_h)
        every = max(10, fast_steps // 40)
        fast = run_fast(dataset_dir, root / "run_fast", fast_steps, every, cfg.seed, held)
        load["after_fast"] = os.getloadavg()
        ref_base = ReferenceConfig(
            rays_per_step=cfg.reference_rays, coarse_samples=cfg.reference_samples[0], fine_samples=cfg.reference_samples[1]
        )
        budget = cfg.reference_seconds or fast["train_seconds"]
        ref = run_reference(dataset_dir, ref_base, budget, eval_every_s, cfg.seed, held)
        load["after_reference"] = os.getloadavg()
        sfm = None
        if sfm_steps > 0:
            _log("SfM-posed run")
            sfm_dir, sfm_s = make_dataset(root, views, width, cfg.seed, "sfm")
            sfm_ds = load_dataset(sfm_dir)
            run = RunConfig(preset="fast", steps=sfm_steps, seed=cfg.seed, log_every=max(10, sfm_steps // 20))
            res = train(sfm_dir, root / "run_sfm", run)
            sfm = {
                "ingest_seconds": sfm_s,
                "posed_frames": len(sfm_ds.indices("train")) + len(sfm_ds.indices("test")),
                "frames": len(sfm_ds.frames),
                "steps": sfm_steps,
                "held_out_frames": [sfm_ds.frames[i].name for i in sfm_ds.indices("test")],
                "rays_per_s_median": statistics.median(h.rays_per_s for h in res.history),
                "held_out": evaluate_run(res)["held_out"],
            }
        ref_best = max(ref["curve"], key=lambda p: p["raw_psnr"])
        speed = speedups(fast["curve"], ref_best)
        # Judged strictly: wall-clock with compilation, fast's first evaluation at or above the level.
        speedup = speed["seconds"]["ratio_at_eval"]
        h = fast["held_out"]
        over_noisy = h["raw_psnr_vs_clean"] - base["noisy"]["full"]["raw_psnr"]
        over_nlm = h["raw_psnr_vs_clean"] - base["nlm_raw"]["full"]["raw_psnr"]
        targets = {
            "fast_rays_per_s": {"value": fast["rays_per_s_median"], "target": TARGET_RAYS_PER_S, "met": fast["rays_per_s_median"] >= TARGET_RAYS_PER_S},
            "raw_psnr_over_noisy_db": {"value": over_noisy, "target": TARGET_OVER_NOISY_DB, "met": over_noisy >= TARGET_OVER_NOISY_DB},
            "raw_psnr_over_nlm_db": {"value": over_nlm, "target": TARGET_OVER_NLM_DB, "met": over_nlm >= TARGET_OVER_NLM_DB},
            "speedup_to_reference_best": {"value": speedup, "target": TARGET_SPEEDUP, "met": speedup is not None and speedup >= TARGET_SPEEDUP},
        }  # fmt: skip
        load["end"] = os.getloadavg()
        sheet = fast.pop("contact_sheet")
        if sheet is not None:
            # As a JPEG: the PNG of 12 noisy tiles is megabytes, too big to keep in the repository.
            from PIL import Image

            with Image.open(sheet) as img, atomic_output(RESULTS / f"{name}_fast_contact_sheet.jpg") as tmp:
                img.convert("RGB").save(tmp, quality=85)
        plot = write_curves(
            RESULTS / f"{name}.png", fast, ref, base,
            f"dark-room, {views} views {width}x{width * 3 // 4}: fast vs RawNeRF reference ({pixels} sampled held-out pixels)",
        )  # fmt: skip

        print_table(
            "Throughput (training, median of log lines)",
            ["model", "rays/s", "steps", "train s", "rays/step"],
            [
                ["fast", fast["rays_per_s_median"], fast["steps"], fast["train_seconds"], fast["rays_per_step"]],
                ["reference", ref["rays_per_s_median"], ref["steps"], ref["train_seconds"], ref["config"]["rays_per_step"]],
            ],
        )
        sfm_rows = []
        if sfm is not None:
            sh = sfm["held_out"]
            sfm_rows.append(["fast, SfM poses (own held-out)", sh["raw_psnr_vs_clean"], sh["srgb_psnr_vs_clean"], sh["srgb_ssim_vs_clean"]])
        print_table(
            f"Held-out vs clean truth, full images ({len(held.indices)} views, mean)",
            ["method", "raw PSNR dB", "sRGB PSNR dB", "sRGB SSIM"],
            [
                ["noisy input", base["noisy"]["full"]["raw_psnr"], base["noisy"]["full"]["srgb_psnr"], "-"],
                ["NLM on raw (oracle h)", base["nlm_raw"]["full"]["raw_psnr"], base["nlm_raw"]["full"]["srgb_psnr"], "-"],
                ["NLM on sRGB (oracle h)", "-", base["nlm_srgb"]["full"]["srgb_psnr"], "-"],
                ["fast", h["raw_psnr_vs_clean"], h["srgb_psnr_vs_clean"], h["srgb_ssim_vs_clean"]],
                *sfm_rows,
                ["reference", f"(not rendered: ~{held.clean[0].size // 3 / ref['render_rays_per_s']:.0f} s a view)", "-", "-"],
            ],
        )
        print_table(
            f"Held-out vs clean truth at {pixels} sampled pixels",
            ["method", "raw PSNR dB", f"raw, dark (<{DARK}) dB", "sRGB PSNR dB", "at s"],
            [
                [label, p["raw_psnr"], p["raw_psnr_dark"], p["srgb_psnr"], p.get("seconds", "-")]
                for label, p in (
                    ("noisy input", base["noisy"]["sample"]),
                    ("NLM on raw (oracle h)", base["nlm_raw"]["sample"]),
                    ("fast (final)", fast["final_sample"]),
                    ("reference (final)", ref["final_sample"]),
                    ("reference (best)", ref_best),
                )
            ],
        )
        print_table(
            "Targets",
            ["target", "value", "needed", "met"],
            [[k, "n/a" if t["value"] is None else t["value"], t["target"], t["met"]] for k, t in targets.items()],
        )
        print_table(
            f"Time to the reference's best sampled raw PSNR ({ref_best['raw_psnr']:.2f} dB)",
            ["clock", "reference s", "fast s (at eval)", "fast s (interp.)", "ratio (at eval)", "ratio (interp.)"],
            [
                [clock, v["reference_s"], v["fast_s"]["at_eval_s"], v["fast_s"]["interpolated_s"], v["ratio_at_eval"], v["ratio_interpolated"]]
                for clock, v in speed.items()
            ],
        )
        print(f"compilation (estimated): fast {fast['compile_seconds_estimate']:.1f} s, reference {ref['compile_seconds_estimate']:.1f} s")
        print(f"load average (1, 5, 15 min): {load}")
        if sfm is not None:
            print(
                f"SfM-posed fast run: {sfm['posed_frames']}/{sfm['frames']} frames posed, held out {', '.join(sfm['held_out_frames'])}; "
                f"its noisy input scores {sfm['held_out']['input_raw_psnr_vs_clean']:.2f} dB raw, "
                f"{sfm['held_out']['input_srgb_psnr_vs_clean']:.2f} dB sRGB"
            )
        write_json(
            name,
            {
                "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
                "capture": {"preset": "dark-room", "views": views, "mosaic": [width, width * 3 // 4], "held_out": [f.name for f in held.frames],
                            "capture_and_ingest_s": capture_s, "poses": "true (transforms.json)"},
                "eval_pixels": pixels,
                "baselines": base,
                "fast": fast,
                "reference": ref,
                "reference_best": ref_best,
                "speedup_to_reference_best": speed,
                "targets": targets,
                "sfm_run": sfm,
                "load_average": load,
                "devices": [str(d) for d in jax.devices()],
                "plot": str(plot.relative_to(RESULTS.parent.parent)),
                "bench_seconds": time.perf_counter() - t_bench,
            },
        )  # fmt: skip
    finally:
        if cfg.workdir is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main(tyro.cli(BenchConfig))
