"""rawnerf-train: a posed dataset -> a trained RawNeRF run."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated

import tyro

from ..nerf.training.config import RunConfig


@dataclasses.dataclass(frozen=True)
class TrainCommand:
    """Train a RawNeRF scene on a dataset made by rawnerf-ingest.

    The field is fitted to the noisy linear raw images directly with RawNeRF's
    weighted loss, each frame scaled by its relative exposure and a learned
    per-channel shutter calibration per exposure group. Progress prints the step, the
    loss, the PSNR of the training batch, rays/s and the time left. At the end the
    held-out views are rendered and scored (metrics.json), with plots and a contact
    sheet in RUN_DIR/plots. Checkpoints are written atomically with checksums; --resume
    continues an interrupted (even killed) run exactly where it stopped, falling back
    to the previous checkpoint if the newest is damaged. A step whose loss or
    gradients are not finite is skipped and reported; a long run of them restores
    the last good state with a lower learning rate.

    The model has only the parts the data calls for: exposure calibration with
    several exposure groups, clipping at white where pixels saturated, a NeRF-W
    transient head when a short static probe finds objects that come and go,
    and per-image colour gains when brightness varies beyond the exposure. Each
    decision is printed with its reason (lines starting "model:") and saved in
    config.json; --transients, --appearance and --pose-refinement (a learned
    correction of each camera) force a part on or off.

    --minutes M bounds the whole command, from its start to metrics.json: loading,
    the probe (its steps at most a tenth of M; none under 3.3 minutes, where its
    compilation would cost more than it is worth), compiling and timing the step, training and
    the final evaluation (its time estimated and set aside). If the machine slows
    down, training stops early at the step the time runs out. The last lines
    ("time: ...") say how the time was spent; metrics.json holds them ("time").
    """

    dataset_dir: Annotated[Path, tyro.conf.Positional]
    """Dataset directory written by rawnerf-ingest."""
    output: Annotated[Path, tyro.conf.arg(aliases=["-o"])]
    """Run directory (created; must be new unless --resume)."""
    run: Annotated[RunConfig, tyro.conf.OmitArgPrefixes] = RunConfig()
    """How to train: rawnerf.nerf.training.config.RunConfig, the library's own config."""
    resume: bool = False
    """Continue the run in --output from its newest valid checkpoint (with its saved settings)."""
    distributed: bool = False
    """Join a multi-host run through jax.distributed before training (see
    rawnerf.nerf.training.devices): every host runs the same command on the same dataset."""


def _fmt_time(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 60)}m{int(s % 60):02d}s" if s >= 60 else f"{s:.0f}s"


def run(args: TrainCommand, start: float | None = None) -> int:
    """The command; ``start``: when it started (a perf_counter reading; default now), where
    its ``--minutes`` budget begins."""
    start = time.perf_counter() if start is None else start
    from ..nerf.outputs.evaluate import evaluate_run
    from ..nerf.outputs.report import describe_held_out
    from ..nerf.training.budget import Budget, time_lines, time_record
    from ..nerf.training.rundir import LogLine
    from ..nerf.training.loop import run_plan
    from ..nerf.training.plan import plan_run
    from ..rawio import RawnerfError

    if args.distributed:
        from ..nerf.training.devices import initialize_distributed

        initialize_distributed()

    def show(line: LogLine) -> None:
        print(
            f"step {line.step:6d}/{line.total}  loss {line.loss:8.4f}  psnr {line.psnr:5.2f} dB  "
            f"{line.rays_per_s / 1000:6.1f}k rays/s  elapsed {_fmt_time(line.elapsed_s)}  eta {_fmt_time(line.eta_s)}"
            + (f"  skipped {line.skipped}" if line.skipped else ""),
            flush=True,
        )

    def warn(message: str) -> None:
        print(f"rawnerf-train: warning: {message}", file=sys.stderr, flush=True)

    try:
        # A resumed run keeps its saved step count: no budget.
        budget = None if args.run.minutes is None or args.resume else Budget.of_minutes(args.run.minutes, start)
        plan = plan_run(args.dataset_dir, args.output, args.run, resume=args.resume, budget=budget,
                        on_note=lambda note: print(f"model: {note}", flush=True), on_warning=warn)  # fmt: skip
        result = run_plan(plan, on_log=show, on_warning=warn)
        spent = plan.times.spent.plus(training=result.train_seconds)
        stopped = result.step < plan.saved.total_steps

        def record(evaluation_s: float) -> dict:
            return time_record(spent.plus(evaluation=evaluation_s), time.perf_counter() - start, budget,
                               evaluation_reserved_s=plan.times.evaluation_reserved_s, planned_steps=plan.saved.total_steps,
                               stopped_at=result.step if stopped else None,
                               step=None if plan.times.timing is None else dataclasses.asdict(plan.times.timing))  # fmt: skip

        metrics = evaluate_run(result, time_record=record)
    except RawnerfError as exc:
        print(f"rawnerf-train: error: {exc}", file=sys.stderr)
        return 1
    h = metrics["held_out"]
    print(f"trained {result.step} steps in {_fmt_time(result.train_seconds)} ({result.rays_per_s / 1000:.1f}k rays/s), "
          f"peak memory {metrics['peak_memory_mib']:.0f} MiB, total {_fmt_time(time.perf_counter() - start)}")  # fmt: skip
    if "held_out_poses" in metrics:
        print(metrics["held_out_poses"]["note"])
    for line in describe_held_out(h):
        print(line)
    for c in metrics["calibration"]:
        if not c["reference"]:
            print(f"exposure group {c['group']}: learned per-channel scale {[round(v, 4) for v in c['scale']]}")
    for line in time_lines(metrics["time"]):
        print(line)
    print(f"outputs: {args.output}/metrics.json, {args.output}/plots/")
    return 0


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()  # --minutes counts from here: before JAX is imported (in run)
    sys.exit(run(tyro.cli(TrainCommand, args=argv, prog="rawnerf-train"), start))


if __name__ == "__main__":
    main(sys.argv[1:])
