"""rawnerf-train: a posed dataset -> a trained RawNeRF run."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated, Literal

import tyro


@dataclasses.dataclass(frozen=True)
class TrainArgs:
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
    """

    dataset_dir: Annotated[Path, tyro.conf.Positional]
    """Dataset directory written by rawnerf-ingest."""
    output: Annotated[Path, tyro.conf.arg(aliases=["-o"])]
    """Run directory (created; must be new unless --resume)."""
    preset: Literal["fast", "balanced", "quality", "auto"] = "fast"
    """Model size and sampling: fast (minutes), balanced, quality (longest), or auto: the
    preset that the measurements of bench/tradeoff.py (shipped as nerf/training/preset_table.json)
    say reaches the best held-out PSNR within --minutes (needs --minutes; the choice and
    its reason are printed)."""
    steps: int | None = None
    """Training steps (default: the preset's, or what fits in --minutes)."""
    minutes: float | None = None
    """Train for about this long instead of a step count."""
    resume: bool = False
    """Continue the run in --output from its newest valid checkpoint."""
    seed: int = 0
    """Seed of the initialisation and of the ray sampling."""
    log_every: int = 100
    """Print a progress line every N steps."""
    checkpoint_every: int = 500
    """Write a checkpoint every N steps (the last 3 are kept)."""
    rays_per_step: int | None = None
    """Rays per training step (default: the preset's)."""
    sampler: Literal["uniform", "proposal"] | None = None  # rawnerf.nerf.training.config.Sampler (JAX loads after parsing)
    """Where the samples go along each ray (default: the preset's; every preset uses
    proposal): uniform (stratified), or proposal: a small density grid learns where the
    surfaces are and the samples are drawn there (mip-NeRF 360's proposal sampling;
    fewer rays per second, more quality per minute: see the README's bench/field.py row)."""
    devices: int = 0
    """Devices to split each step's rays over, parameters replicated (0: all local
    devices; 1: no sharding). The rays per step must be a multiple of it."""
    transients: Literal["auto", "on", "off"] = "auto"
    """NeRF-W transient head (objects in some images only): auto = on when the probe
    finds localised outliers in some frames; renders then show the static scene, and
    rawnerf-develop --views train writes each image's transient mask."""
    appearance: Literal["auto", "on", "off"] = "auto"
    """Per-image colour gains: auto = on when frame brightness varies beyond the exposure."""
    pose_refinement: Literal["auto", "on", "off"] = "auto"
    """Learned correction of each training camera (auto: off; it has not paid for its
    30 % cost on the captures measured). Held-out cameras with SfM poses are aligned
    to their frames before scoring either way."""
    lambda_u: float = 0.01
    """Transient density regulariser (NeRF-W's lambda_u), with the transient head on."""
    probe_steps: int = 200
    """Steps of the static probe behind the auto decisions (at most a fifth of the run)."""
    distributed: bool = False
    """Join a multi-host run through jax.distributed before training (see
    rawnerf.nerf.training.devices): every host runs the same command on the same dataset."""


def _fmt_time(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 60)}m{int(s % 60):02d}s" if s >= 60 else f"{s:.0f}s"


def run(args: TrainArgs) -> int:
    from ..nerf.outputs.evaluate import evaluate_run
    from ..nerf.outputs.report import describe_held_out
    from ..nerf.training.config import RunConfig
    from ..nerf.training.loop import LogLine, train
    from ..rawio import RawnerfError

    if args.distributed:
        from ..nerf.training.devices import initialize_distributed

        initialize_distributed()
    run_cfg = RunConfig(
        preset=args.preset,
        steps=args.steps,
        minutes=args.minutes,
        seed=args.seed,
        log_every=args.log_every,
        checkpoint_every=args.checkpoint_every,
        rays_per_step=args.rays_per_step,
        sampler=args.sampler,
        devices=args.devices,
        transients=args.transients,
        appearance=args.appearance,
        pose_refinement=args.pose_refinement,
        lambda_u=args.lambda_u,
        probe_steps=args.probe_steps,
    )

    def show(line: LogLine) -> None:
        print(
            f"step {line.step:6d}/{line.total}  loss {line.loss:8.4f}  psnr {line.psnr:5.2f} dB  "
            f"{line.rays_per_s / 1000:6.1f}k rays/s  elapsed {_fmt_time(line.elapsed_s)}  eta {_fmt_time(line.eta_s)}"
            + (f"  skipped {line.skipped}" if line.skipped else ""),
            flush=True,
        )

    def warn(message: str) -> None:
        print(f"rawnerf-train: warning: {message}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    try:
        result = train(args.dataset_dir, args.output, run_cfg, resume=args.resume, on_log=show,
                       on_note=lambda note: print(f"model: {note}", flush=True), on_warning=warn)  # fmt: skip
        metrics = evaluate_run(result, args.dataset_dir)
    except RawnerfError as exc:
        print(f"rawnerf-train: error: {exc}", file=sys.stderr)
        return 1
    h = metrics["held_out"]
    print(f"trained {result.steps} steps in {_fmt_time(result.train_seconds)} ({result.rays_per_s / 1000:.1f}k rays/s), "
          f"peak memory {metrics['peak_memory_mib']:.0f} MiB, total {_fmt_time(time.perf_counter() - t0)}")  # fmt: skip
    if "held_out_poses" in metrics:
        print(metrics["held_out_poses"]["note"])
    for line in describe_held_out(h):
        print(line)
    for c in metrics["calibration"]:
        if not c["reference"]:
            print(f"exposure group {c['group']}: learned per-channel scale {[round(v, 4) for v in c['scale']]}")
    print(f"outputs: {args.output}/metrics.json, {args.output}/plots/")
    return 0


def main(argv: list[str] | None = None) -> None:
    sys.exit(run(tyro.cli(TrainArgs, args=argv, prog="rawnerf-train")))


if __name__ == "__main__":
    main(sys.argv[1:])
