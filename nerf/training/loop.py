"""The training loop: a :class:`.plan.RunPlan` executed step by step into its run directory.

:func:`train` is the whole of ``rawnerf-train``'s training: :func:`.plan.plan_run`,
then :func:`run_plan`. The run directory's layout is :mod:`rawnerf.nerf.training.rundir`'s.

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

Time budget: a plan made under one (:mod:`.budget`) has a ``deadline``, moved earlier
by as much as the steps run slower than when they were timed (the evaluation after
it will be slower too). If the clock passes it before the last step, the
loop stops at that step (not before step :data:`.plan.MIN_STEPS`) as it would at the
last: health check, log line, checkpoint,
and an event line ``{"event": "deadline", ...}``; the run is finished and evaluable
at that step, and ``resume`` would continue it to the planned total.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from ...rawio import RawnerfError
from .rundir import LogLine, RunDir, TrainedRun
from .checkpoint import save_checkpoint
from .budget import Budget
from .config import RunConfig
from .health import Health, params_finite, skip_runs, with_lr_scale
from .plan import MIN_STEPS, MakeStep, RunPlan, plan_run
from .step import make_train_step


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=2)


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
    budget: Budget | None = None,
) -> TrainedRun:
    """Trains the dataset into ``run_dir``: :func:`.plan.plan_run`, then :func:`run_plan`.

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
        budget: the time budget of the whole command this training is part of (the
            steps are sized so that it ends, final evaluation included, in time);
            None: ``run.minutes`` from this call, if given.

    Raises:
        RawnerfError: an unusable dataset, a run directory in the way (or nothing
            to resume), or a run that keeps producing non-finite steps after
            ``run.max_restores`` restores.
    """
    plan = plan_run(dataset_dir, run_dir, run, resume=resume, on_note=on_note, on_warning=on_warning, make_step=make_step,
                    budget=budget)  # fmt: skip
    return run_plan(plan, on_log=on_log, on_warning=on_warning, stop_after=stop_after)


def run_plan(
    plan: RunPlan,
    *,
    on_log: Callable[[LogLine], None] = lambda line: None,
    on_warning: Callable[[str], None] = _warn,
    stop_after: int | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> TrainedRun:
    """Runs ``plan`` to its last step, ``stop_after``, or the step at which ``clock()``
    passes ``plan.times.deadline`` (told to ``on_warning``); see the module docstring."""
    files, run, model, total = plan.files, plan.run, plan.model, plan.saved.total_steps
    _open_log(plan)
    origin = plan.origin
    state, step, health, history = origin.state, origin.step, origin.health, list(origin.history)
    if not params_finite(state.params):
        raise RawnerfError(files.checkpoints, f"the checkpoint of step {step} holds non-finite parameters")
    step_fn = plan.make_step(with_lr_scale(model, health.lr_scale))
    end = total if stop_after is None else min(total, stop_after)
    check_every = max(1, min(run.log_every, run.max_consecutive_skips))
    t_start = clock()
    elapsed0 = history[-1].elapsed_s if history else 0.0
    t_last, step_last, steps_run = t_start, step, 0
    good = (state, step)  # the newest state that passed a health check with its last step applied
    pending: list[jax.Array] = []  # skip flags of the steps since the last health check
    with open(files.log, "ab") as log_file:

        def log_record(record: dict[str, Any]) -> None:
            log_file.write((json.dumps(record) + "\n").encode())
            log_file.flush()

        while step < end:
            state, metrics = step_fn(state, plan.data, plan.base_key)
            pending.append(metrics["skipped"])
            step += 1
            steps_run += 1
            may_stop = plan.times.deadline is not None and MIN_STEPS <= step < end
            if may_stop and _past(plan, plan.times.deadline, pending, clock, t_start, steps_run):  # type: ignore[arg-type]
                end = step
                log_record({"event": "deadline", "step": step, "total": total})
                on_warning(f"time budget reached at step {step} of {total}: training stops here "
                           f"(--resume would go on to {total})")  # fmt: skip
            if step % check_every and step % run.log_every and step % run.checkpoint_every and step != end:
                continue
            health, reason = _check_health(pending, health, state, step, run, log_record, on_warning)
            pending = []
            if reason is not None:
                health = _restored_health(health, run, files, step, reason)
                failed, (state, step) = step, good
                step_fn = plan.make_step(with_lr_scale(model, health.lr_scale))
                log_record({"event": "restore", "step": failed, "to_step": step, "lr_scale": health.lr_scale,
                            "restores": health.restores, "reason": reason})  # fmt: skip
                on_warning(f"step {failed}: {reason}; restored the state of step {step} and cut the learning rate to "
                           f"{health.lr_scale:g}x (restore {health.restores} of at most {run.max_restores})")  # fmt: skip
                t_last, step_last = clock(), step
                continue
            if health.consecutive == 0:
                good = (state, step)
            if step % run.log_every == 0 or step == end:
                now = clock()
                rays_s = model.rays_per_step * (step - step_last) / max(now - t_last, 1e-9)
                t_last, step_last = now, step
                line = LogLine(
                    step=step,
                    total=total,
                    loss=float(metrics["loss"]),
                    psnr=float(-10 * np.log10(max(float(metrics["mse"]), 1e-12))),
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
                save_checkpoint(files.checkpoints, state, plan.base_key, step, keep=run.keep_checkpoints, run=sidecar)
    if not params_finite(state.params):  # the loop restores before this could happen; never hand one out
        raise RawnerfError(files.root, "training ended with non-finite parameters")
    seconds = clock() - t_start
    return TrainedRun(run_dir=files.root, saved=plan.saved, dataset=plan.dataset, space=plan.space, state=state, step=end,
                      history=tuple(history), health=health, train_seconds=seconds,
                      rays_per_s=model.rays_per_step * steps_run / max(seconds, 1e-9))  # fmt: skip


def _past(plan: RunPlan, deadline: float, pending: list[jax.Array], clock: Callable[[], float], t_start: float, steps: int) -> bool:
    """Whether the clock has passed ``deadline`` once the step before the newest is done.

    Steps are queued ahead of the device; waiting for the one before the newest keeps
    one step in flight and makes the clock read work done, not work queued. When the
    steps done ran slower than the plan timed them, the deadline comes earlier by as
    much of the evaluation reserved after it: that will be slower too (a loaded machine).
    """
    if len(pending) > 1:
        jax.block_until_ready(pending[-2])
    now = clock()
    if plan.times.timing is not None and plan.times.evaluation_reserved_s is not None and steps > 2:
        slower = (now - t_start) / (steps - 1) / max(plan.times.timing.step_s, 1e-9)
        deadline -= plan.times.evaluation_reserved_s * max(0.0, slower - 1.0)
    return now >= deadline


def _open_log(plan: RunPlan) -> None:
    """A new run writes its config and an empty log; a resumed one cuts its log back to its checkpoint."""
    files = plan.files
    if plan.origin.log_bytes is None:
        files.write_config(plan.saved)
        files.log.write_text("")
    elif files.log.is_file():
        os.truncate(files.log, plan.origin.log_bytes)


def _check_health(
    pending: list[jax.Array],
    health: Health,
    state: Any,
    step: int,
    run: RunConfig,
    log_record: Callable[[dict[str, Any]], None],
    on_warning: Callable[[str], None],
) -> tuple[Health, str | None]:
    """The health after the steps whose skip flags are ``pending`` (the last is ``step``), and
    why the last good state must be restored (None: it need not)."""
    flags = np.asarray(jax.device_get(pending), dtype=bool)
    consecutive, longest = skip_runs(flags, health.consecutive)
    health = dataclasses.replace(health, skipped=health.skipped + int(flags.sum()), consecutive=consecutive)
    if flags.any():
        steps = [step - len(flags) + 1 + int(i) for i in np.flatnonzero(flags)]
        log_record({"event": "skipped", "step": step, "steps": steps, "skipped_total": health.skipped})
        on_warning(f"step {_step_ranges(steps)}: non-finite loss or gradients, skipped ({health.skipped} so far)")
    if not params_finite(state.params):
        return health, "the parameters became non-finite"
    if longest >= run.max_consecutive_skips:
        return health, f"{longest} consecutive steps had a non-finite loss or gradients"
    return health, None


def _restored_health(health: Health, run: RunConfig, files: RunDir, step: int, reason: str) -> Health:
    """The health after a restore (the learning rate cut once more), or an error after ``run.max_restores``."""
    if health.restores >= run.max_restores:
        raise RawnerfError(
            files.root,
            f"training failed at step {step}: {reason}, after {health.restores} "
            f"restore{'' if health.restores == 1 else 's'} with the learning "
            f"rate cut to {health.lr_scale:g}x; check the dataset for NaN/Inf pixels or lower the learning "
            f"rate (the checkpoints written so far are kept)",
        )
    return Health(lr_scale=health.lr_scale * run.lr_cut, restores=health.restores + 1, skipped=health.skipped)


def _step_ranges(steps: list[int]) -> str:
    """[3, 4, 5, 9] -> "3-5, 9"."""
    runs: list[list[int]] = []
    for s in steps:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)
