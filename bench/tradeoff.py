"""Benchmark: the speed-accuracy trade of the presets, with baselines, scaling and numerical extremes.

One run on this machine:

1. **Scenes**: ``dark-room``, ``hdr-bracket`` and ``orbit`` synthetic captures
   (:mod:`rawnerf.synth`, camera JPEG previews included) ingested with their true
   poses (:func:`scoring.make_dataset`); held-out views scored at a fixed sample of
   pixels against their clean truth (:mod:`scoring`).
2. **Methods**, each in its own process (``bench/trade_worker.py``, so peak memory
   is its own): every preset of :data:`rawnerf.nerf.training.presets.PRESETS` *as it is at
   run time*, the paper's reference model, LDR NeRF (the fast field on the 8-bit
   JPEGs) and, where a capture has several exposure groups, RawNeRF with the
   exposure calibration frozen. Each records PSNR (raw and sRGB) over wall-clock,
   rays/s, peak memory and model size. On ``dark-room`` each preset is also run
   at several budgets, each with its schedule sized to the budget: the table
   behind ``--preset auto`` (written to ``nerf/training/preset_table.json``), with
   each preset's overheads on the command's clock: the real ``rawnerf-train
   --minutes`` run once per preset on the same dataset (:func:`command_overheads`),
   its seconds besides training (load+analysis, probe, compile, evaluation, other).
3. **Baselines**: the noisy input, oracle-tuned non-local means, the camera JPEG.
4. **Scaling** (``bench/scaling.py``): cost per step against image count,
   resolution, samples per ray and grid size, render and ingest time, time to a
   fixed quality against image count; power-law exponents.
5. **Extremes** (``bench/extremes.py``): ISO 100 and 102400, 12 stops in one
   capture, near-black, saturated; finiteness, skipped steps and the quality reached.

Outputs: ``bench/results/tradeoff.json``, plots in ``docs/bench/``, ``BENCHMARKS.md``
(from ``bench/BENCHMARKS.template.md``) and ``nerf/training/preset_table.json``.

Run: ``.venv/bin/python -m bench.tradeoff`` (the full run: two to three hours on
2 cores) or ``--quick`` (tiny captures, 15-second budgets, a subset of the methods
off dark-room, two or three points a scaling sweep: about 10 minutes on 2 cores
shared with other work, most of it jit compilation). ``--from-json FILE`` only
regenerates the documents from an earlier run's JSON. ``--overheads-only``
measures only the presets' command overheads on the dark-room dataset and writes
them into the shipped ``preset_table.json`` (its points untouched).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import string
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from . import extremes as extremes_bench
from . import scaling as scaling_bench
from .common import machine, print_table, write_json
from .minutes import command_time
from .scoring import NLM_H_GRID, baselines, held_out_set, log, make_dataset
from .trade_worker import Job, jpeg_input_scores

from rawnerf.dataset.format import load_dataset
from rawnerf.nerf.training.auto import TOLERANCE_DB, choose_preset, table_from_json
from rawnerf.nerf.training.presets import PRESETS
from rawnerf.nerf.outputs.report import pyplot, save_figure
from rawnerf.rawio import atomic_output

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
#: The training worker, run as a module from the repository root (``python -m bench.trade_worker``).
WORKER = "bench.trade_worker"
DOCS = REPO / "docs" / "bench"
TEMPLATE = BENCH / "BENCHMARKS.template.md"
BENCHMARKS = REPO / "BENCHMARKS.md"
PRESET_TABLE = REPO / "nerf" / "training" / "preset_table.json"
SCENES = ("dark-room", "hdr-bracket", "orbit")
AUTO_MINUTES = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)
#: The stages of the command besides training (:mod:`rawnerf.nerf.training.budget`).
OVERHEAD_STAGES = ("load", "probe", "compile", "evaluation", "other")


@dataclasses.dataclass(frozen=True)
class TradeoffConfig:
    quick: bool = False
    """Tiny captures, short runs and a subset of the methods off dark-room (minutes, not hours)."""
    scenes: tuple[str, ...] = SCENES
    """Capture presets to train on."""
    views: int | None = None
    """Raw frames a capture (default 24; quick 10)."""
    width: int | None = None
    """Mosaic width (default 512: 256x192 binned; quick 128); the height is 3/4 of it."""
    budgets: tuple[float, ...] | None = None
    """Seconds of steps for each preset on dark-room, one run each (default 60 120 300; quick 15)."""
    budget_s: float | None = None
    """Seconds of steps of every other run (default: the largest budget)."""
    reference_steps: int | None = None
    """Steps of the reference model (default: what fits the budget; quick 4)."""
    reference_rays: int = 256
    """Rays a reference step (the paper: 16384, minutes a step here)."""
    reference_samples: tuple[int, int] = (64, 64)
    """Coarse and fine samples per ray of the reference (the paper: 128 128)."""
    eval_pixels: int | None = None
    """Held-out pixels sampled for the scores (default 2048; quick 1024)."""
    nlm_h: tuple[float, ...] = NLM_H_GRID
    """NLM strengths tried by the oracle, as multiples of the view's true RMS noise."""
    extremes_views: int | None = None
    """Frames of each extreme capture (default 16; quick 8)."""
    extremes_width: int | None = None
    """Their mosaic width (default 128; quick 64)."""
    extremes_steps: int | None = None
    """Steps on each extreme (default 1000; quick 150)."""
    extremes_rays: int | None = None
    """Rays a step on the extremes (default 2048; quick 512)."""
    scaling: bool = True
    """Run the scaling sweeps (bench/scaling.py)."""
    extremes: bool = True
    """Run the extremes (bench/extremes.py)."""
    docs: bool = True
    """Write docs/bench/*.png, BENCHMARKS.md and nerf/training/preset_table.json."""
    from_json: Path | None = None
    """Only regenerate the documents from this earlier result (no training)."""
    jax_cache: Path | None = None
    """A persistent jit cache shared by the runs: faster reruns, but compile times then read low (development only)."""
    seed: int = 0
    workdir: Path | None = None
    """Keep captures, datasets and job files here (default: a temporary folder, removed)."""
    overhead_minutes: float = 3.0
    """The --minutes of the command runs that measure each preset's overheads."""
    overheads_only: bool = False
    """Only measure the presets' command overheads on dark-room and write them into the
    shipped nerf/training/preset_table.json (no other training)."""


@dataclasses.dataclass(frozen=True)
class Settings:
    """A config with every default resolved."""

    quick: bool
    scenes: tuple[str, ...]
    others: tuple[str, ...] | None  # the methods (labels) run off dark-room; None: all
    views: int
    width: int
    holdout_every: int
    budgets: tuple[float, ...]
    budget_s: float
    reference_steps: int | None
    reference_rays: int
    reference_samples: tuple[int, int]
    eval_pixels: int
    nlm_h: tuple[float, ...]
    extremes_views: int
    extremes_width: int
    extremes_steps: int
    extremes_rays: int
    seed: int
    jax_cache: str | None


def resolve(cfg: TradeoffConfig) -> Settings:
    q = cfg.quick
    pick = lambda v, quick, full: v if v is not None else (quick if q else full)  # noqa: E731
    budgets = tuple(sorted(pick(cfg.budgets, (15.0,), (60.0, 120.0, 300.0))))
    views = pick(cfg.views, 10, 24)
    for scene in cfg.scenes:
        if scene not in SCENES:
            raise SystemExit(f"unknown scene {scene!r}; choose from {', '.join(SCENES)}")
    return Settings(
        quick=q,
        scenes=tuple(cfg.scenes),
        others=("fast", "fast, calibration frozen") if q else None,
        views=views,
        width=pick(cfg.width, 128, 512),
        holdout_every=4 if views < 16 else 8,
        budgets=budgets,
        budget_s=cfg.budget_s if cfg.budget_s is not None else max(budgets),
        reference_steps=pick(cfg.reference_steps, 4, None),
        reference_rays=cfg.reference_rays,
        reference_samples=tuple(cfg.reference_samples),  # type: ignore[arg-type]
        eval_pixels=pick(cfg.eval_pixels, 1024, 2048),
        nlm_h=tuple(cfg.nlm_h),
        extremes_views=pick(cfg.extremes_views, 8, 16),
        extremes_width=pick(cfg.extremes_width, 64, 128),
        extremes_steps=pick(cfg.extremes_steps, 150, 1000),
        extremes_rays=pick(cfg.extremes_rays, 512, 2048),
        seed=cfg.seed,
        jax_cache=str(cfg.jax_cache) if cfg.jax_cache else None,
    )


# --- planning and running the trainings ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Planned:
    """One training of a scene: a label for the tables and the worker's job (less the dataset)."""

    label: str
    method: str
    preset: str = "fast"
    calibration_lr_scale: float | None = None  # None: the preset's
    budget_s: float = 0.0
    steps: int | None = None


def plan(scene: str, groups: int, s: Settings) -> list[Planned]:
    """The trainings of ``scene`` (see the module docstring): on dark-room every preset at every budget."""
    budgets = s.budgets if scene == "dark-room" else (s.budget_s,)
    out = [Planned(name, "preset", name, budget_s=b) for name in PRESETS for b in budgets]
    out.append(Planned("reference", "reference", "reference", budget_s=s.budget_s, steps=s.reference_steps))
    out.append(Planned("LDR NeRF", "ldr", "fast", budget_s=s.budget_s))
    if groups > 1:  # with one exposure group there is nothing to calibrate: it would repeat fast
        out.append(Planned("fast, calibration frozen", "preset", "fast", calibration_lr_scale=0.0, budget_s=s.budget_s))
    if scene != "dark-room" and s.others is not None:
        out = [p for p in out if p.label in s.others]
    return out


def run_worker(job: Job, work: Path, name: str) -> dict[str, Any]:
    """Runs one job in a fresh interpreter; its JSON result (or SystemExit naming the job)."""
    work.mkdir(parents=True, exist_ok=True)
    spec, out = work / f"{name}.job.json", work / f"{name}.result.json"
    spec.write_text(json.dumps(dataclasses.asdict(job), indent=1) + "\n")
    rc = subprocess.run([sys.executable, "-m", WORKER, str(spec), str(out)], cwd=REPO).returncode
    if rc != 0 or not out.is_file():
        raise SystemExit(f"{spec}: the training worker failed (exit {rc}); its output is above")
    return json.loads(out.read_text())


def run_scene(scene: str, root: Path, s: Settings, step_s: dict[str, float]) -> dict[str, Any]:
    """Capture, baselines and every planned training of one scene.

    ``step_s``: median seconds a step measured so far, by preset: later runs of the
    same model take their step count from it instead of probing again (updated here).
    """
    log(f"{scene}: capture of {s.views} views of {s.width}x{s.width * 3 // 4}")
    ds_dir, capture_s = make_dataset(root / scene, s.views, s.width, s.seed, "file", scene=scene, jpeg=True, holdout_every=s.holdout_every)
    dataset = load_dataset(ds_dir)
    held = held_out_set(dataset, s.eval_pixels, s.seed)
    exposure = dataset.manifest.exposure
    log(f"{scene}: baselines on {len(held.indices)} held-out views")
    base = baselines(held, s.nlm_h)
    base["jpeg"] = {"sample": jpeg_input_scores(dataset, held)}
    runs = []
    for k, p in enumerate(plan(scene, len(exposure.groups), s)):
        steps = p.steps
        if steps is None and p.preset in step_s:
            steps = max(10, int(round(p.budget_s / step_s[p.preset])))
        job = Job(
            method=p.method, dataset=str(ds_dir), budget_s=p.budget_s, preset=p.preset, calibration_lr_scale=p.calibration_lr_scale, steps=steps,
            eval_pixels=s.eval_pixels, seed=s.seed, reference_rays=s.reference_rays, reference_samples=s.reference_samples,
            jax_cache=s.jax_cache,
        )  # fmt: skip
        log(f"{scene}: {p.label}, budget {p.budget_s:.0f} s" + (f" ({steps} steps)" if steps else ""))
        result = run_worker(job, root / scene / "jobs", f"{k:02d}_{p.method}_{p.preset}")
        step_s.setdefault(p.preset, result["step_s_median"])
        runs.append({"label": p.label, "method": p.method, "preset": p.preset, "budget_s": p.budget_s,
                     "calibration_lr_scale": p.calibration_lr_scale, **result})  # fmt: skip
    return {
        "capture": {
            "preset": scene, "views": s.views, "mosaic": [s.width, s.width * 3 // 4],
            "binned": [int(dataset.images.shape[2]), int(dataset.images.shape[1])],
            "train_views": len(dataset.indices("train")), "held_out": [f.name for f in held.frames],
            "exposure_groups": len(exposure.groups), "stops_spanned": exposure.stops_spanned,
            "capture_and_ingest_s": capture_s, "poses": "true (transforms.json)",
        },
        "baselines": base,
        "runs": runs,
        "load_average_after": os.getloadavg(),
    }  # fmt: skip


def run_extremes(root: Path, s: Settings) -> dict[str, Any]:
    cfg = extremes_bench.FitConfig(preset="fast", steps=s.extremes_steps, rays_per_step=s.extremes_rays, seed=s.seed)
    compiled: dict[Any, Any] = {}
    out = {}
    holdout = 8 if s.extremes_views >= 16 else 0
    for case in extremes_bench.EXTREMES:
        log(f"extremes: {case.name}")
        ds = extremes_bench.make_extreme_dataset(root / "extremes", case, s.extremes_views, s.extremes_width, s.seed, holdout_every=holdout)
        out[case.name] = {"description": case.description, **extremes_bench.fit_extreme(ds, cfg, compiled)}
    return {"config": dataclasses.asdict(cfg), "views": s.extremes_views, "mosaic_width": s.extremes_width, "cases": out}


# --- the auto-preset table ----------------------------------------------------------------------


def command_overheads(dataset: Path, work: Path, minutes: float) -> dict[str, Any]:
    """Each preset's seconds besides training in a real ``rawnerf-train --minutes`` run on ``dataset``.

    From the command's own record (metrics.json ``time``); ``other`` also takes the
    interpreter's start and exit, which the command's clock cannot see (its wall
    time from outside less the seconds it counted).
    """
    out: dict[str, Any] = {}
    for name in PRESETS:
        log(f"overheads: rawnerf-train --preset {name} --minutes {minutes:g}")
        r = command_time(dataset, work / f"overhead_{name}", minutes, name)
        if r["time"] is None:
            raise SystemExit(f"{r['command']} failed (exit {r['returncode']}): {' '.join(r['warnings'])}")
        st = r["time"]["stages_s"]
        seconds = {k: float(st[k]) for k in OVERHEAD_STAGES}
        seconds["other"] += max(0.0, r["wall_s"] - r["time"]["used_s"])
        out[name] = {"overhead_s": seconds, "training_s": st["training"], "wall_s": r["wall_s"], "budget_s": r["budget_s"],
                     "steps": r["steps"], "load_before": r["load_before"], "load_after": r["load_after"]}  # fmt: skip
    return out


def clock_note(overheads: dict[str, Any] | None, minutes: float, date: str) -> str:
    """The table's ``clock`` field: what its seconds mean and how the overheads were measured."""
    if not overheads:
        return "the run's --minutes budget in seconds (steps sized by the same probe), jit compilation excluded"
    load = " ".join(f"{v:.1f}" for v in next(iter(overheads.values()))["load_before"])
    return ("the command's: a point's seconds are seconds of training steps (its budget of steps in bench/tradeoff.py, "
            "compilation excluded); each preset's overhead_s are the seconds the real command spends besides training "
            f"(rawnerf-train --minutes {minutes:g} --preset P on this dataset, {date}, load average {load} at the first), "
            "added by --preset auto: a budget of M minutes gives a preset M*60 - sum(overhead_s) seconds of training")  # fmt: skip


def with_overheads(table: dict[str, Any], overheads: dict[str, Any], minutes: float, date: str) -> dict[str, Any]:
    """``table`` with each measured preset's ``overhead_s`` and the ``clock`` saying how they were measured."""
    presets = {name: {**entry, **({"overhead_s": overheads[name]["overhead_s"]} if name in overheads else {})}
               for name, entry in table["presets"].items()}  # fmt: skip
    return {**table, "clock": clock_note(overheads, minutes, date), "presets": presets,
            "overheads": {"minutes": minutes, "date": date, "runs": overheads}}  # fmt: skip


def _is_preset_run(run: dict[str, Any], name: str) -> bool:
    """A run of preset ``name`` exactly as it is (not a variant of it)."""
    return run["method"] == "preset" and run["preset"] == name and run.get("calibration_lr_scale") is None


def preset_table(result: dict[str, Any]) -> dict[str, Any]:
    """``nerf/training/preset_table.json`` from the dark-room runs (see :mod:`rawnerf.nerf.training.auto`).

    With several budget runs of a preset, each run's final point (its schedule
    sized to it); with one, that run's scored points along the way too (mid-schedule,
    so a little pessimistic for the shorter times).
    """
    scene = result["scenes"]["dark-room"]
    presets: dict[str, Any] = {}
    for name in result["presets"]:
        runs = sorted((r for r in scene["runs"] if _is_preset_run(r, name)),
                      key=lambda r: r["budget_s"])  # fmt: skip
        if not runs:
            continue
        if len(runs) > 1:
            # The budget, not the measured time: --minutes sizes its steps by the same probe, so
            # "--minutes M" gets what the M-minute run got even when the probe misjudged the load.
            points = [{"seconds": r["budget_s"], "train_s": r["final"]["train_s"], "raw_psnr": r["final"]["raw_psnr"],
                       "srgb_psnr": r["final"]["srgb_psnr"], "steps": r["steps"], "rays": r["steps"] * r["rays_per_step"],
                       "schedule": "sized to this budget"}
                      for r in runs]  # fmt: skip
        else:
            last = runs[0]["steps"]
            points = [{"seconds": p["train_s"], "raw_psnr": p["raw_psnr"], "srgb_psnr": p["srgb_psnr"], "steps": p["step"],
                       "rays": p["step"] * runs[0]["rays_per_step"],
                       "schedule": "sized to this budget" if p["step"] == last else f"mid-schedule of {last} steps"}
                      for p in runs[0]["curve"] if p["step"] > 0]  # fmt: skip
        presets[name] = {"rays_per_s": runs[-1]["rays_per_s"], "points": points}
    c = scene["capture"]
    table = {
        "format": "rawnerf-preset-table",
        "version": 1,
        "metric": "raw_psnr",
        "scene": f"dark-room, {c['train_views']} training views of {c['binned'][0]}x{c['binned'][1]} binned px",
        "clock": clock_note(None, 0.0, ""),
        "made_by": result["command"],
        "mode": result["mode"],
        "date": result["date"],
        "machine": {k: result["machine"][k] for k in ("cpu_model", "cpus", "ram_gib", "versions")},
        "presets": presets,
    }
    measured = result.get("overheads")
    return table if not measured else with_overheads(table, measured["runs"], measured["minutes"], measured["date"])


# --- documents ----------------------------------------------------------------------------------


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "-" if not np.isfinite(v) else f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _db(v: float) -> str:
    return f"{v:.2f}" if np.isfinite(v) else "-"


def scene_rows(scene: dict[str, Any]) -> list[list[Any]]:
    rows = []
    base = scene["baselines"]
    rows.append(["noisy input", "-", "-", "-", "-", "-", "-", _db(base["noisy"]["sample"]["raw_psnr"]), _db(base["noisy"]["sample"]["srgb_psnr"]), "-", "-", "-", "-"])
    rows.append(["NLM on raw (oracle h)", "-", "-", "-", "-", "-", "-", _db(base["nlm_raw"]["sample"]["raw_psnr"]), _db(base["nlm_raw"]["sample"]["srgb_psnr"]), "-", "-", "-", "-"])
    if "jpeg" in base:
        rows.append(["camera JPEG", "-", "-", "-", "-", "-", "-", _db(base["jpeg"]["sample"]["raw_psnr"]), _db(base["jpeg"]["sample"]["srgb_psnr"]), "-", "-", "-", "-"])
    for r in scene["runs"]:
        f = r["final"]
        rows.append([
            r["label"], f"{r['budget_s']:.0f}", r["steps"], f"{f['train_s']:.1f}", f"{f['seconds']:.1f}", f"{r['compile_s']:.1f}",
            f"{r['rays_per_s']:.0f}", _db(f["raw_psnr"]), _db(f["srgb_psnr"]), f"{r['memory_mib']['peak_rss']:.0f}",
            f"{r['model']['parameters']:,}", f"{r['model']['bytes'] / 2**20:.2f}", r["skipped_steps"],
        ])  # fmt: skip
    return rows


SCENE_HEADER = ["method", "budget s", "steps", "train s", "wall s", "compile s", "rays/s", "raw PSNR", "sRGB PSNR",
                "peak RSS MiB", "parameters", "model MiB", "skipped"]  # fmt: skip


def _largest_runs(scene: dict[str, Any]) -> list[dict[str, Any]]:
    """Per label, the run with the largest budget (the curves shown)."""
    best: dict[str, dict[str, Any]] = {}
    for r in scene["runs"]:
        if r["label"] not in best or r["budget_s"] > best[r["label"]]["budget_s"]:
            best[r["label"]] = r
    return list(best.values())


def plot_scene(path: Path, name: str, scene: dict[str, Any]) -> Path:
    plt = pyplot()

    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=90)
    base = scene["baselines"]
    for ax, key, label in ((axes[0], "raw_psnr", "raw PSNR"), (axes[1], "srgb_psnr", "sRGB PSNR")):
        for r in _largest_runs(scene):
            pts = [p for p in r["curve"] if p["seconds"] > 0]
            ax.plot([p["seconds"] for p in pts], [p[key] for p in pts], "o-", ms=3, label=f"{r['label']} ({r['rays_per_s']:.0f} rays/s)")
        budget_runs = [r for r in scene["runs"] if r["method"] == "preset" and r not in _largest_runs(scene)]
        for r in budget_runs:
            ax.plot([r["final"]["seconds"]], [r["final"][key]], "k*", ms=7)
        ax.axhline(base["noisy"]["sample"][key], color="grey", ls="--", label="noisy input")
        ax.axhline(base["nlm_raw"]["sample"][key], color="k", ls=":", label="NLM (raw, oracle h)")
        if "jpeg" in base:
            ax.axhline(base["jpeg"]["sample"][key], color="tab:brown", ls="-.", label="camera JPEG")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("wall-clock seconds of training, with compilation (log)")
        ax.set_ylabel(f"held-out {label} vs clean (dB)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    c = scene["capture"]
    extra = "; stars: shorter-budget runs" if any(r["method"] == "preset" and r not in _largest_runs(scene) for r in scene["runs"]) else ""
    fig.suptitle(f"{name}: {c['train_views']} views of {c['binned'][0]}x{c['binned'][1]}, {len(c['held_out'])} held out{extra}", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_scaling(path: Path, scaling: dict[str, Any]) -> Path:
    plt = pyplot()
    from matplotlib import ticker

    sweeps = [sw for sw in scaling["sweeps"].values() if len(sw["x"]) >= 2]
    cols = 4
    rows = (len(sweeps) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(14, 3.4 * rows), dpi=80, squeeze=False)
    for ax, sw in zip(axes.ravel(), sweeps):
        x, y = np.asarray(sw["x"], float), np.asarray(sw["cost"], float)
        ax.loglog(x, y, "o", label="measured")
        if np.isfinite(sw["k"]):
            xs = np.geomspace(x.min(), x.max(), 20)
            ax.loglog(xs, sw["c"] * xs ** sw["k"], "-", label=f"k = {sw['k']:.2f} ({sw['growth']})")
        # Ticks at the measured values, plainly written (log axes over a small range clutter otherwise).
        ax.xaxis.set_major_locator(ticker.FixedLocator(x))
        ax.xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_locator(ticker.NullLocator())
        ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.yaxis.set_minor_formatter(ticker.FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.set_xlabel(sw["unit"])
        ax.set_ylabel(sw.get("cost_name", ""))
        ax.set_title(sw["factor"], fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(sweeps) :]:
        ax.axis("off")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_extremes(path: Path, ext: dict[str, Any]) -> Path:
    plt = pyplot()

    names = list(ext["cases"])
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), dpi=90)
    for ax, key, label in ((axes[0], "raw_psnr", "raw PSNR"), (axes[1], "srgb_psnr", "sRGB PSNR")):
        init = [ext["cases"][n]["initial"][key] for n in names]
        final = [ext["cases"][n]["final"][key] for n in names]
        ax.bar(x - 0.2, init, 0.4, label="initial state")
        ax.bar(x + 0.2, final, 0.4, label=f"after {ext['config']['steps']} steps")
        if key == "raw_psnr":
            ax.plot(x, [ext["cases"][n]["noisy_raw_psnr"] for n in names], "k_", ms=20, mew=2, label="noisy input")
        ax.set_xticks(x, names, fontsize=8)
        ax.set_ylabel(f"{label} vs clean, all frames (dB)")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def _machine_table(result: dict[str, Any]) -> str:
    m = result["machine"]
    v = m["versions"]
    load = result["load_average"]
    rows = [
        ["CPU", m["cpu_model"]],
        ["cores", f"{m['cpus']} ({m['cpus_usable']} usable)"],
        ["RAM", f"{m['ram_gib']:.1f} GiB" if m["ram_gib"] else "?"],
        ["system", m["system"]],
        ["Python", m["python"]],
        ["jax / jaxlib", f"{v['jax']} / {v['jaxlib']}"],
        ["numpy, optax", f"{v['numpy']}, {v['optax']}"],
        ["devices", ", ".join(result["devices"])],
        ["load average (1, 5, 15 min)", "; ".join(f"{k}: {' '.join(f'{x:.1f}' for x in val)}" for k, val in load.items())],
    ]
    return md_table(["", ""], rows)


def _budget_table(result: dict[str, Any]) -> str:
    scene = result["scenes"].get("dark-room")
    if scene is None:
        return "(dark-room was not run)"
    budgets = sorted({r["budget_s"] for r in scene["runs"] if r["method"] == "preset"})
    rows = []
    for name in result["presets"]:
        cells = []
        for b in budgets:
            r = next((r for r in scene["runs"] if _is_preset_run(r, name) and r["budget_s"] == b), None)
            cells.append("-" if r is None else f"{r['final']['raw_psnr']:.2f} / {r['final']['srgb_psnr']:.2f} ({r['steps']} steps)")
        rows.append([name, *cells])
    return md_table(["preset", *[f"{b:.0f} s" for b in budgets]], rows)


def _auto_table(table: dict[str, Any]) -> str:
    parsed = table_from_json(table, "nerf/training/preset_table.json")
    rows = []
    for m in AUTO_MINUTES:
        name, why = choose_preset(m, parsed, names=tuple(PRESETS))
        rows.append([f"{m:g}", name, why])
    return md_table(["--minutes", "preset", "why (printed by rawnerf-train)"], rows)


def _scaling_summary(scaling: dict[str, Any]) -> str:
    lines = []
    for key, sw in scaling["sweeps"].items():
        if not np.isfinite(sw["k"]):
            lines.append(f"- **{sw['factor']}**: no exponent (a run reached the level at its first evaluation).")
            continue
        lines.append(f"- **{sw['factor']}** ({' '.join(f'{v:g}' for v in sw['x'])}): cost grows **{sw['growth']}**, "
                     f"k = {sw['k']:.2f} (worst fit residual {100 * sw['max_rel_residual']:.0f} %)."
                     + (f" The training data's memory grows with k = {sw['memory_fit']['k']:.2f} "
                        f"({' '.join(f'{v:.3g}' for v in sw['data_mib'])} MiB; measured RSS added "
                        f"{' '.join(f'{v:.3g}' for v in sw['rss_added_mib'])} MiB)." if key == "images" else "")
                     + (f" {sw['note'][:1].upper()}{sw['note'][1:]}." if sw.get("note") else ""))  # fmt: skip
    return "\n".join(lines)


def _shutter(seconds: float) -> str:
    return f"{seconds:g}" if seconds >= 1 else f"1/{1 / seconds:.0f}"


def _shutters(lo: float, hi: float) -> str:
    return _shutter(lo) if lo == hi else f"{_shutter(lo)} to {_shutter(hi)}"


def _extremes_table(ext: dict[str, Any]) -> str:
    rows = []
    for name, r in ext["cases"].items():
        held = r.get("held_out")
        rows.append([
            name, r["description"], f"{r['iso']:g}", _shutters(r["shutter_min_s"], r["shutter_max_s"]), f"{r['exposure_ratio']:g}",
            f"{100 * r['mean_signal']:.2f}", f"{100 * r['saturated_fraction']:.1f}", _db(r["noisy_raw_psnr"]),
            f"{_db(r['initial']['raw_psnr'])} / {_db(r['initial']['srgb_psnr'])}", f"{_db(r['final']['raw_psnr'])} / {_db(r['final']['srgb_psnr'])}",
            "-" if held is None else f"{_db(held['final']['raw_psnr'])} / {_db(held['final']['srgb_psnr'])} (noisy {_db(held['noisy_raw_psnr'])})",
            r["skipped_steps"], "yes" if r["params_finite"] and r["losses_finite"] else "**NO**",
        ])  # fmt: skip
    header = ["case", "capture", "ISO", "shutter s", "exposure ratio", "mean signal %", "saturated %", "noisy raw PSNR",
              "initial raw / sRGB", "final raw / sRGB", "held-out final", "skipped steps", "all finite"]  # fmt: skip
    return md_table(header, rows)


def write_documents(result: dict[str, Any]) -> dict[str, str]:
    """Plots, ``nerf/training/preset_table.json`` and ``BENCHMARKS.md`` from a result; returns what was written."""
    DOCS.mkdir(parents=True, exist_ok=True)
    written: dict[str, str] = {}
    sections = []
    for name, scene in result["scenes"].items():
        plot = plot_scene(DOCS / f"tradeoff_{name}.png", name, scene)
        written[f"plot_{name}"] = str(plot.relative_to(REPO))
        c = scene["capture"]
        sections.append(
            f"### {name}\n\n{c['train_views']} training views of {c['binned'][0]}x{c['binned'][1]} binned pixels, "
            f"held out: {', '.join(c['held_out'])}; {c['exposure_groups']} exposure group(s) over {c['stops_spanned']:g} stops.\n\n"
            f"{md_table(SCENE_HEADER, scene_rows(scene))}\n\n![{name}](docs/bench/tradeoff_{name}.png)"
        )
    table_md = "(no dark-room run: the preset table was not rewritten)"
    if "dark-room" in result["scenes"]:
        table = preset_table(result)
        with atomic_output(PRESET_TABLE) as tmp:
            Path(tmp).write_text(json.dumps(table, indent=1) + "\n")
        written["preset_table"] = str(PRESET_TABLE.relative_to(REPO))
        table_md = _auto_table(table)
    scaling = result.get("scaling")
    if scaling is not None:
        written["plot_scaling"] = str(plot_scaling(DOCS / "scaling.png", scaling).relative_to(REPO))
    ext = result.get("extremes")
    if ext is not None:
        written["plot_extremes"] = str(plot_extremes(DOCS / "extremes.png", ext).relative_to(REPO))
    s = result["settings"]
    quick = result["mode"] == "quick"
    caveats = [
        "Scores are on sampled held-out pixels of synthetic scenes with exact ground truth; real captures add pose "
        "error, which `bench/train.py` measures separately (an SfM-posed run).",
        "The reference model is far too slow for a CPU (tens of rays/s): in these budgets it takes only a few steps, "
        "which is the point of the comparison, not a verdict on the architecture.",
        "Preset curves in the scene plots are single runs with their schedule sized to the largest budget: their early "
        "points are mid-schedule (learning rate still high). The budget table runs each budget separately.",
    ]
    if quick:
        caveats.insert(0, "**This is a `--quick` run** (tiny captures, short budgets, a subset of the methods off dark-room): "
                          "it checks the machinery; the full run is the measurement.")  # fmt: skip
    fields = {
        "mode_note": ("> **Quick run.** These numbers come from `python -m bench.tradeoff --quick`: tiny captures and budgets "
                      "of seconds. Regenerate with the full run before quoting them.") if quick else
                     # Commands recorded before bench became a package ran the script by path.
                     ("Full run of `bench/tradeoff.py`." if result["command"].strip().endswith(("bench.tradeoff", "bench/tradeoff.py")) else
                      "Run of `bench/tradeoff.py` with the settings in the command below (the defaults take longer)."),
        "command": result["command"],
        "date": result["date"],
        "bench_minutes": f"{result['bench_seconds'] / 60:.1f}",
        "commands": "\n".join([
            "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test,bench]' --config-settings editable_mode=strict",
            ".venv/bin/python -m bench.tradeoff            # the full run (all of the below)",
            ".venv/bin/python -m bench.tradeoff --quick    # a few minutes: tiny captures, a subset",
            ".venv/bin/python -m bench.scaling [--quick]   # the scaling sweeps alone",
            ".venv/bin/python -m pytest tests/test_extremes.py tests/test_auto.py",
        ]),
        "machine_table": _machine_table(result),
        "capture_note": f"{s['views']} frames of {s['width']}x{s['width'] * 3 // 4} mosaics (binned to half), every "
                        f"{s['holdout_every']}th held out",
        "eval_pixels": str(s["eval_pixels"]),
        "preset_names": ", ".join(f"`{p}`" for p in result["presets"]),
        "reference_note": f"{s['reference_samples'][0]} + {s['reference_samples'][1]} samples, {s['reference_rays']} rays a step",
        "scene_sections": "\n\n".join(sections),
        "budget_table": _budget_table(result),
        "tolerance": f"{TOLERANCE_DB:g}",
        "auto_table": table_md,
        "scaling_note": "Power-law fits `cost ~ x^k` of each sweep (`bench/scaling.py`; its docstring says how each "
                        "is measured). Step costs are timed interleaved, medians of several rounds." if scaling else "",
        "scaling_table": md_table(scaling_bench.HEADER, scaling_bench.table_rows(scaling)) if scaling else "(not run)",
        "scaling_summary": _scaling_summary(scaling) if scaling else "",
        "extremes_note": (f"`bench/extremes.py`: {ext['views']} frames of {ext['mosaic_width']}x{ext['mosaic_width'] * 3 // 4} "
                          f"mosaics each, the `fast` model, {ext['config']['steps']} steps of {ext['config']['rays_per_step']} "
                          "rays with the library's guarded train step, scored on every frame against its clean truth "
                          "(raw / sRGB PSNR, dB); `tests/test_extremes.py` runs the same cases tiny. Training must never "
                          "produce NaN or Inf: `all finite` checks every parameter and every loss.") if ext else "",
        "extremes_table": _extremes_table(ext) if ext else "(not run)",
        "extremes_plot": "![extremes](docs/bench/extremes.png)" if ext else "",
        "scaling_plot": "![scaling](docs/bench/scaling.png)" if scaling else "",
        "caveats": "\n".join(f"- {c}" for c in caveats),
    }  # fmt: skip
    text = string.Template(TEMPLATE.read_text()).substitute(fields)
    with atomic_output(BENCHMARKS) as tmp:
        Path(tmp).write_text(text)
    written["benchmarks"] = str(BENCHMARKS.relative_to(REPO))
    return written


def print_summary(result: dict[str, Any]) -> None:
    for name, scene in result["scenes"].items():
        print_table(f"{name}: held-out sampled pixels vs clean truth", SCENE_HEADER, scene_rows(scene))
    if result.get("scaling"):
        print_table("Scaling (power-law fits)", scaling_bench.HEADER, scaling_bench.table_rows(result["scaling"]))
    if result.get("extremes"):
        print("\nExtremes\n" + _extremes_table(result["extremes"]))


def main(cfg: TradeoffConfig) -> None:
    if cfg.from_json is not None:
        result = json.loads(Path(cfg.from_json).read_text())
        print_summary(result)
        for k, v in write_documents(result).items():
            print(f"wrote {v}")
        return
    s = resolve(cfg)
    t0 = time.perf_counter()
    load: dict[str, Any] = {"start": os.getloadavg()}
    root = Path(cfg.workdir) if cfg.workdir else Path(tempfile.mkdtemp(prefix="bench-tradeoff-"))
    root.mkdir(parents=True, exist_ok=True)
    if cfg.overheads_only:
        try:
            ds_dir, _ = make_dataset(root / "dark-room", s.views, s.width, s.seed, "file", scene="dark-room", jpeg=True,
                                     holdout_every=s.holdout_every)  # fmt: skip
            runs = command_overheads(ds_dir, root, cfg.overhead_minutes)
            table = with_overheads(json.loads(PRESET_TABLE.read_text()), runs, cfg.overhead_minutes, time.strftime("%Y-%m-%d %H:%M %Z"))
            with atomic_output(PRESET_TABLE) as tmp:
                Path(tmp).write_text(json.dumps(table, indent=1) + "\n")
            print(json.dumps(table["overheads"], indent=1))
            print(f"wrote {PRESET_TABLE.relative_to(REPO)}")
        finally:
            if cfg.workdir is None:
                shutil.rmtree(root, ignore_errors=True)
        return
    try:
        import jax

        step_s: dict[str, float] = {}
        scenes = {}
        overheads = None
        for scene in s.scenes:
            scenes[scene] = run_scene(scene, root, s, step_s)
            load[f"after {scene}"] = os.getloadavg()
            if scene == "dark-room":
                runs = command_overheads(root / scene / "dataset_file", root / scene, cfg.overhead_minutes)
                overheads = {"minutes": cfg.overhead_minutes, "date": time.strftime("%Y-%m-%d %H:%M %Z"), "runs": runs}
                load["after the overheads"] = os.getloadavg()
        ext = run_extremes(root, s) if cfg.extremes else None
        if ext is not None:
            load["after extremes"] = os.getloadavg()
        scaling = None
        if cfg.scaling:
            scaling = scaling_bench.measure(scaling_bench.resolve(scaling_bench.ScalingConfig(quick=s.quick)), root / "scaling")
            load["after scaling"] = os.getloadavg()
        load["end"] = os.getloadavg()
        result = {
            "mode": "quick" if s.quick else "full",
            "command": " ".join([".venv/bin/python", "-m", "bench.tradeoff", *sys.argv[1:]]),
            "date": time.strftime("%Y-%m-%d %H:%M %Z"),
            "settings": dataclasses.asdict(s),
            "presets": list(PRESETS),
            "preset_configs": {k: dataclasses.asdict(v) for k, v in PRESETS.items()},
            "devices": [str(d) for d in jax.devices()],
            "machine": machine(),
            "load_average": load,
            "scenes": scenes,
            "extremes": ext,
            "scaling": scaling,
            "overheads": overheads,
            "bench_seconds": time.perf_counter() - t0,
        }
        write_json("tradeoff", result)
        print_summary(result)
        if cfg.docs:
            for v in write_documents(result).values():
                print(f"wrote {v}")
    finally:
        if cfg.workdir is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main(tyro.cli(TradeoffConfig))
