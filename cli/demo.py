"""rawnerf-demo: the whole pipeline on a built-in synthetic capture, in a few minutes.

synth (a dark, noisy room shot at high ISO) -> develop one raw frame (PNG + EXR) ->
ingest (SfM on the previews) -> train the ``fast`` preset -> score the held-out
views -> render the held-out views and a camera path (EXR + PNG + depth).
Each stage is a library call, the same the rawnerf-* commands make.
"""

from __future__ import annotations

import dataclasses
import resource
import sys
import time
from pathlib import Path
from typing import Annotated

import tyro


@dataclasses.dataclass(frozen=True)
class DemoArgs:
    """Run the whole rawnerf pipeline on a built-in synthetic dark-room capture.

    Writes OUTPUT/capture (the raw files and their exact ground truth), OUTPUT/develop
    (one raw frame developed to PNG and HDR EXR), OUTPUT/dataset (the posed dataset),
    OUTPUT/run (the trained scene, metrics and plots) and OUTPUT/renders (held-out
    views and a camera path as EXR, PNG and depth). Ends by printing the PSNR reached
    against the noisy inputs and the clean ground truth.
    """

    output: Annotated[Path, tyro.conf.Positional] = Path("demo-out")
    """Folder for everything the demo writes (replaced if it exists)."""
    scene: str = "dark-room"
    """Synthetic capture preset: dark-room, hdr-bracket, orbit or transients."""
    views: int = 24
    """Raw frames in the capture."""
    steps: int = 1500
    """Training steps of the fast preset."""
    path_frames: int = 24
    """Frames of the rendered camera path."""
    seed: int = 0


def _stage(name: str, t0: float) -> None:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"[{time.perf_counter() - t0:6.1f} s] {name} (peak memory {peak:.0f} MiB)", flush=True)


def run(args: DemoArgs) -> int:
    import shutil

    from ..dataset.ingest import IngestConfig, ingest
    from ..isp.develop import DevelopParams, plan_develop
    from ..isp.inputs import load_input
    from ..isp.output import write_developed
    from ..nerf.outputs.evaluate import evaluate_run
    from ..nerf.outputs.export import ExportOptions, export_summary, export_views
    from ..nerf.outputs.report import describe_held_out
    from ..nerf.training.rundir import load_run
    from ..nerf.training.config import RunConfig
    from ..nerf.training.loop import train
    from ..rawio import RawnerfError
    from ..synth.capture import make_capture
    from ..synth.files import capture_files
    from ..synth.presets import preset_by_name

    out = args.output
    t0 = time.perf_counter()
    try:
        if out.exists():
            shutil.rmtree(out)
        preset = dataclasses.replace(preset_by_name(args.scene), views=args.views)
        make_capture(out / "capture", preset, seed=args.seed)
        _stage(f"synth: {args.views} raw frames of '{args.scene}' in {out / 'capture'}", t0)

        first = sorted(capture_files(out / "capture").raw_folder.iterdir())[0]
        img = load_input(first)
        plan = plan_develop(img.rgb, img.metadata, DevelopParams(), saturated=img.saturated, source=str(first))
        for suffix in ("png", "exr"):
            write_developed(out / "develop" / f"{first.stem}.{suffix}", img.rgb, plan,
                            saturated=img.saturated, metadata=img.metadata, source=str(first))  # fmt: skip
        _stage(f"develop: {first.name} -> {out / 'develop'} (.png, .exr)", t0)

        report = ingest(out / "capture", out / "dataset", IngestConfig())
        _stage(f"ingest: {report.posed} of {len(report.frames)} frames posed -> {out / 'dataset'}", t0)

        def show(line) -> None:  # noqa: ANN001
            if line.step % 500 == 0 or line.step == line.total:
                print(f"  step {line.step}/{line.total}  psnr {line.psnr:.2f} dB  {line.rays_per_s / 1000:.1f}k rays/s", flush=True)

        result = train(out / "dataset", out / "run", RunConfig(preset="fast", steps=args.steps, log_every=100), on_log=show,
                       on_note=lambda note: print(f"  model: {note}", flush=True))  # fmt: skip
        _stage(f"train: {result.step} steps at {result.rays_per_s / 1000:.1f}k rays/s -> {out / 'run'}", t0)
        metrics = evaluate_run(result)
        _stage("evaluate: held-out views scored", t0)

        run_ = load_run(out / "run")
        test = export_views(run_, out / "renders" / "test", ExportOptions(views="test"))
        path = export_views(run_, out / "renders" / "path", ExportOptions(views="path", path_frames=args.path_frames, depth=True))
        _stage(f"render: test {export_summary(test)}; path {export_summary(path)}", t0)
    except RawnerfError as exc:
        print(f"rawnerf-demo: error: {exc}", file=sys.stderr)
        return 1
    h = metrics["held_out"]
    print("\nDone. Outputs:")
    for label, p in (("capture", "capture"), ("developed raw", "develop"), ("dataset", "dataset"), ("run", "run"),
                     ("plots", "run/plots"), ("held-out renders", "renders/test"), ("path renders", "renders/path")):  # fmt: skip
        print(f"  {label:17s} {out / p}")
    lines = ([metrics["held_out_poses"]["note"]] if "held_out_poses" in metrics else []) + describe_held_out(h)
    for line in lines:
        print(line[0].upper() + line[1:])
    print(f"Total {time.perf_counter() - t0:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> None:
    sys.exit(run(tyro.cli(DemoArgs, args=argv, prog="rawnerf-demo")))


if __name__ == "__main__":
    main(sys.argv[1:])
