"""Training a dataset into a run directory: the loop, evaluation and outputs.

A run directory holds::

    config.json        the resolved run and model config (what ``--resume`` reuses)
    checkpoints/       ckpt_XXXXXXXX.npz + .json (see :mod:`.checkpoint`), the last few
    log.jsonl          one line per logged step: step, loss, psnr, rays/s, seconds;
                       and one per event ({"event": "skipped" | "restore", "step": ...})
    metrics.json       at the end: held-out metrics, time, throughput, calibration
    plots/             loss.png, psnr.png and contact_sheet.png

The loop itself only calls the jitted step; everything on the host (logging,
evaluation, checkpoints, health checks) happens every N steps, so the device
(CPU or GPU) is kept busy.

Crash safety: every file is replaced atomically, and each checkpoint's sidecar
records the loop's host-side state at that step (:class:`Health`, the length of
``log.jsonl``), so ``resume`` after a ``kill -9`` anywhere continues with the
exact state, rays (step ``k`` draws with ``fold_in(base, k)``) and learning rate
an uninterrupted run has at that step, and the log is cut back to that step.

Numerical health: the train step skips a step whose loss or gradients are not
finite. The loop reads those flags at each health check (every
``min(log_every, max_consecutive_skips)`` steps), logs the skipped steps, and
after ``max_consecutive_skips`` in a row (or non-finite parameters, which the
step should never produce) goes back to the last good state, rebuilds the step
with both learning rates cut by ``lr_cut`` and goes on; after ``max_restores``
such restores it stops with an error. No checkpoint, and no finished run, has
non-finite parameters.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ...dataset.format import load_dataset
from ...rawio import RawnerfError
from ..model.config import ModelConfig, model_from_json, model_to_json
from ..model.loss import TrainData
from ..model.render import SceneSpace
from .analysis import (
    Decision,
)
from .checkpoint import latest_checkpoint, list_checkpoints, save_checkpoint
from .config import RunConfig
from .data import sensor_sites, space_from_manifest, starting_radiance, train_data
from .devices import ray_sharding, replicate
from .health import Health, params_finite, skip_runs, with_lr_scale
from .plan import (
    auto_preset,
    decide_parts,
    device_mesh,
    model_for_run,
    placed,
    steps_for_minutes,
    with_parts,
)
from .presets import fit_to_images, preset
from .step import TrainState, init_state, make_train_step


@dataclasses.dataclass(frozen=True)
class LogLine:
    step: int
    total: int
    loss: float
    psnr: float  # raw-space PSNR of the training batch (from its MSE)
    rays_per_s: float
    elapsed_s: float
    eta_s: float
    skipped: int  # steps skipped so far (non-finite loss or gradients)

    @staticmethod
    def from_json(record: dict[str, Any]) -> LogLine:
        return LogLine(**{f.name: record[f.name] for f in dataclasses.fields(LogLine)})


StepFn = Callable[[TrainState, TrainData, jax.Array], tuple[TrainState, dict[str, jnp.ndarray]]]


#: Builds the jitted step of a model config (``make_train_step``'s signature); a parameter of
#: :func:`train` so tests can wrap the real step (e.g. to feed it NaNs).
MakeStep = Callable[[ModelConfig, SceneSpace, int], StepFn]


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload, indent=1) + "\n")
    os.replace(tmp, path)


def _step_ranges(steps: list[int]) -> str:
    """[3, 4, 5, 9] -> "3-5, 9"."""
    runs: list[list[int]] = []
    for s in steps:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def _resumed_log(path: Path, log_bytes: int | None, start: int) -> list[LogLine]:
    """Cuts ``log.jsonl`` back to the checkpoint resumed from; returns its progress lines.

    ``log_bytes``: the log's length when that checkpoint was written (None for
    checkpoints that did not record it: lines after ``start`` are dropped).
    """
    if not path.is_file():
        return []
    data = path.read_bytes()
    if log_bytes is not None:
        data = data[:log_bytes]
    kept, history = 0, []
    for raw in data.splitlines(keepends=True):
        try:
            record = json.loads(raw)
        except ValueError:
            break  # a line cut short by the interruption
        if not raw.endswith(b"\n") or (log_bytes is None and int(record.get("step", 0)) > start):
            break
        kept += len(raw)
        if "event" not in record:
            history.append(LogLine.from_json(record))
    os.truncate(path, kept)
    return history


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=2)


@dataclasses.dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    state: TrainState
    model: ModelConfig
    space: SceneSpace
    steps: int
    train_seconds: float
    rays_per_s: float
    history: tuple[LogLine, ...]
    health: Health = Health()


def train(
    dataset_dir: str | os.PathLike[str],
    run_dir: str | os.PathLike[str],
    run: RunConfig = RunConfig(),
    *,
    resume: bool = False,
    on_log: Callable[[LogLine], None] = lambda line: None,
    on_note: Callable[[str], None] = lambda note: None,
    on_warning: Callable[[str], None] = _warn,
    stop_after: int | None = None,
    make_step: MakeStep = make_train_step,
) -> TrainResult:
    """Trains the dataset into ``run_dir`` (see the module docstring).

    Args:
        resume: continue from the newest valid checkpoint, with the saved config.
        on_log: called with each progress line.
        on_note: called with each model decision and its reason (for people).
        on_warning: called with each problem the run recovers from: an unusable
            checkpoint, skipped steps, a restore (a ``UserWarning`` by default).
        stop_after: stop (after checkpointing) at this step without finishing; for
            tests of interruption and resumption.
        make_step: builds the jitted train step of a model config; the default is
            the real one (tests wrap it).

    Raises:
        RawnerfError: an unusable dataset, a run directory in the way (or nothing
            to resume), or a run that keeps producing non-finite steps after
            ``run.max_restores`` restores.
    """
    dataset = load_dataset(dataset_dir)
    run_dir = Path(run_dir)
    if run.rays_per_step is not None and run.rays_per_step < 1:
        raise RawnerfError(run_dir, f"rays per step must be positive, not {run.rays_per_step}")
    train_idx = dataset.indices("train")
    if not train_idx:
        raise RawnerfError(dataset_dir, "the dataset has no posed training frame")
    space = space_from_manifest(dataset.manifest)
    data = train_data(dataset, train_idx)
    num_groups = len(dataset.manifest.exposure.groups)
    reference_group = dataset.manifest.exposure.reference_group
    config_path = run_dir / "config.json"
    ckpt_dir = run_dir / "checkpoints"
    log_path = run_dir / "log.jsonl"
    if resume:
        if not config_path.is_file():
            raise RawnerfError(run_dir, "nothing to resume (no config.json); start without --resume")
        saved = json.loads(config_path.read_text())
        model = model_from_json(saved["model"])
        run = RunConfig(**saved["run"])
        total = int(saved["total_steps"])
    else:
        if ckpt_dir.is_dir() and any(ckpt_dir.iterdir()):
            raise RawnerfError(run_dir, "already holds a run; pass --resume to continue it or choose another directory")
        if run.preset == "auto":
            run = dataclasses.replace(run, preset=auto_preset(run, run_dir, on_note))
        model, size_why = fit_to_images(preset(run.preset, run.steps), space.intrinsics.width)
        model = model_for_run(model, run)
        total = run.steps or model.optim.total_steps
    mesh = device_mesh(run, model, run_dir, on_note)
    if mesh is not None:
        make_step = functools.partial(make_step, ray_sharding=ray_sharding(mesh))
        data = replicate(data, mesh)
    base_key = jax.random.PRNGKey(run.seed)
    init_key, step_key = jax.random.split(base_key)
    radiance = starting_radiance(dataset, train_idx, data, on_warning)
    n_frames = len(train_idx)
    decisions: list[Decision] = []
    if not resume:
        site_choice = sensor_sites(dataset, train_idx)
        sites = site_choice[0]
        decisions = decide_parts(dataset, train_idx, data, space, model, reference_group, radiance, run, total, size_why,
                                  site_choice)  # fmt: skip
        model = with_parts(model, decisions, run, sites, data.masks)
        for d in decisions:
            on_note(d.line())
    step_fn = make_step(model, space, reference_group)
    state = placed(init_state(init_key, model, num_groups, radiance, n_frames), mesh)
    if not resume and run.minutes is not None and run.steps is None:
        total = steps_for_minutes(step_fn, state, data, step_key, run.minutes)
        model, _ = fit_to_images(preset(run.preset, total), space.intrinsics.width)
        model = with_parts(model_for_run(model, run), decisions, run, sites, data.masks)
        # Only the schedule changed: the compiled step is reused and the fresh state stands.
        step_fn = make_step(model, space, reference_group)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        _write_json(
            config_path,
            {
                "run": dataclasses.asdict(run),
                "model": model_to_json(model),
                "total_steps": total,
                "dataset": str(Path(dataset_dir).resolve()),
                "space": {"parameterisation": space.parameterisation, "near": space.near, "far": space.far, "inner": space.inner},
                "devices": [str(d) for d in jax.devices()],
                "analysis": [d.to_json() for d in decisions],
            },
        )
        log_path.write_text("")
    start, health, history = 0, Health(), []
    if resume:
        found = latest_checkpoint(ckpt_dir, state, on_skip=on_warning)
        if found is not None:
            state, start, health = placed(found.state, mesh), found.step, Health.from_json(found.run)
            if health.lr_scale != 1.0:
                step_fn = make_step(with_lr_scale(model, health.lr_scale), space, reference_group)
        elif list_checkpoints(ckpt_dir):
            on_warning(f"{ckpt_dir}: no usable checkpoint; training starts again from step 0")
        history = _resumed_log(log_path, found.run.get("log_bytes") if found else 0, start)
    if not params_finite(state.params):
        raise RawnerfError(ckpt_dir, f"the checkpoint of step {start} holds non-finite parameters")
    end = total if stop_after is None else min(total, stop_after)
    check_every = max(1, min(run.log_every, run.max_consecutive_skips))
    t_start = time.perf_counter()
    elapsed0 = history[-1].elapsed_s if history else 0.0
    t_last, step_last = t_start, start
    good = (state, start)  # the newest state that passed a health check with its last step applied
    pending: list[jax.Array] = []  # skip flags of the steps since the last health check
    step, steps_run = start, 0
    with open(log_path, "ab") as log_file:

        def log_record(record: dict[str, Any]) -> None:
            log_file.write((json.dumps(record) + "\n").encode())
            log_file.flush()

        while step < end:
            state, metrics = step_fn(state, data, step_key)
            pending.append(metrics["skipped"])
            step += 1
            steps_run += 1
            if step % check_every and step % run.log_every and step % run.checkpoint_every and step != end:
                continue
            flags = np.asarray(jax.device_get(pending), dtype=bool)
            pending = []
            consecutive, longest = skip_runs(flags, health.consecutive)
            health = dataclasses.replace(health, skipped=health.skipped + int(flags.sum()), consecutive=consecutive)
            if flags.any():
                steps = [step - len(flags) + 1 + int(i) for i in np.flatnonzero(flags)]
                log_record({"event": "skipped", "step": step, "steps": steps, "skipped_total": health.skipped})
                on_warning(f"step {_step_ranges(steps)}: non-finite loss or gradients, skipped ({health.skipped} so far)")
            finite = params_finite(state.params)
            if longest >= run.max_consecutive_skips or not finite:
                reason = (f"{longest} consecutive steps had a non-finite loss or gradients" if finite
                          else "the parameters became non-finite")  # fmt: skip
                if health.restores >= run.max_restores:
                    raise RawnerfError(
                        run_dir,
                        f"training failed at step {step}: {reason}, after {health.restores} "
                        f"restore{'' if health.restores == 1 else 's'} with the learning "
                        f"rate cut to {health.lr_scale:g}x; check the dataset for NaN/Inf pixels or lower the learning "
                        f"rate (the checkpoints written so far are kept)",
                    )
                health = Health(lr_scale=health.lr_scale * run.lr_cut, restores=health.restores + 1, skipped=health.skipped)
                failed, (state, step) = step, good
                step_fn = make_step(with_lr_scale(model, health.lr_scale), space, reference_group)
                log_record({"event": "restore", "step": failed, "to_step": step, "lr_scale": health.lr_scale,
                            "restores": health.restores, "reason": reason})  # fmt: skip
                on_warning(f"step {failed}: {reason}; restored the state of step {step} and cut the learning rate to "
                           f"{health.lr_scale:g}x (restore {health.restores} of at most {run.max_restores})")  # fmt: skip
                t_last, step_last = time.perf_counter(), step
                continue
            if consecutive == 0:
                good = (state, step)
            if step % run.log_every == 0 or step == end:
                now = time.perf_counter()
                rays_s = model.rays_per_step * (step - step_last) / max(now - t_last, 1e-9)
                t_last, step_last = now, step
                mse = max(float(metrics["mse"]), 1e-12)
                line = LogLine(
                    step=step,
                    total=total,
                    loss=float(metrics["loss"]),
                    psnr=float(-10 * np.log10(mse)),
                    rays_per_s=rays_s,
                    elapsed_s=elapsed0 + now - t_start,
                    eta_s=(total - step) * model.rays_per_step / max(rays_s, 1e-9),
                    skipped=health.skipped,
                )
                history.append(line)
                log_record(dataclasses.asdict(line))
                on_log(line)
            if step % run.checkpoint_every == 0 or step == end:
                sidecar = {**dataclasses.asdict(health), "log_bytes": log_file.tell()}
                save_checkpoint(ckpt_dir, state, step_key, step, keep=run.keep_checkpoints, run=sidecar)
    if not params_finite(state.params):  # the loop restores before this could happen; never hand one out
        raise RawnerfError(run_dir, "training ended with non-finite parameters")
    seconds = time.perf_counter() - t_start
    return TrainResult(
        run_dir=run_dir,
        state=state,
        model=model,
        space=space,
        steps=end,
        train_seconds=seconds,
        rays_per_s=model.rays_per_step * steps_run / max(seconds, 1e-9),
        history=tuple(history),
        health=health,
    )
