"""Benchmark: the transient head and the analysis that switches it on (issue 8).

Two synthetic captures of the day-lit room, ingested with their true poses:

- ``transients``: the ``transients`` preset, where a few frames each show their
  own coloured bar that no other frame shows;
- ``static``: the same preset with no bars (``transients=0``), same seed.

On each, ``rawnerf-train``'s ``train`` runs the ``fast`` preset for the same step
count with the transient head left to the analysis (``auto``), forced off, and
forced on (on ``transients`` also with lambda_u 0.03 instead of 0.01). Reported:

- the analysis decision and its reason (the head must come on for ``transients``
  and stay off for ``static``);
- static-render raw and sRGB PSNR of the held-out frames against their clean
  truth (pixels where a held-out frame's own bar is seen are left out, since the
  static scene is what is scored);
- for the transient frames, the IoU of the rendered transient mask (opacity > 0.5)
  with the true one and the share of the opacity map that is binary (< 0.1 or > 0.9);
- train time.

Targets: on ``transients`` the head beats no head; on ``static`` forcing the head
on costs under 0.2 dB raw PSNR.

Run: ``.venv/bin/python -m bench.transients [--steps N] [--quick]`` (writes
bench/results/transients.json).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from .common import machine, print_table, write_json
from .scoring import make_dataset

from rawnerf.dataset.format import load_dataset
from rawnerf.nerf.outputs.evaluate import evaluate_run, read_clean_truth
from rawnerf.nerf.outputs.metrics import raw_psnr, srgb_protocol
from rawnerf.nerf.outputs.report import exposed_render, rec709_from_raw
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.outputs.views import renderer_for
from rawnerf.nerf.training.loop import train
from rawnerf.synth.files import capture_files


@dataclasses.dataclass(frozen=True)
class Args:
    steps: int = 1000
    """Training steps of every run."""
    views: int = 24
    width: int = 512
    height: int = 384
    seed: int = 0
    quick: bool = False
    """Tiny captures and few steps: checks the bench runs, not the numbers."""


def _capture(root: Path, name: str, args: Args, transients: int) -> Path:
    """The ``transients`` preset with ``transients`` bars, ingested with its true poses."""
    dataset, _ = make_dataset(root / name, args.views, args.width, args.seed, "file", scene="transients",
                              height=args.height, transients=transients)  # fmt: skip
    return dataset


def _static_scores(result: Any, dataset_dir: Path) -> dict[str, float]:
    """Static-render raw / sRGB PSNR of the held-out frames vs clean truth, bars left out."""
    from PIL import Image

    ds = load_dataset(dataset_dir)
    files = capture_files(ds.manifest.capture)
    render = renderer_for(result)
    ref = ds.manifest.exposure.reference_group
    cal = np.asarray(result.state.params["calibration"])
    raw, srgb = [], []
    for i in ds.indices("test"):
        f = ds.frames[i]
        out = render(result.state.params["field"], ds.world_from_cam()[i])
        est = exposed_render(out["rgb"], f, cal, ref, site_rgb=out.get("site_rgb"),
                             site_weights=result.model.sites.weights)  # fmt: skip
        clean = read_clean_truth(files.view(f.name))
        keep = np.ones(clean.shape[:2], bool)
        bar = files.view(f.name).transient_mask
        if bar.is_file():
            keep = np.asarray(Image.open(bar)) <= 127
        est_k = np.where(keep[..., None], est, clean)
        raw.append(raw_psnr(est_k, clean))
        srgb.append(srgb_protocol(est_k, clean, rec709_from_raw(f))["psnr"])
    return {"raw_psnr": float(np.mean(raw)), "srgb_psnr": float(np.mean(srgb))}


def main(args: Args) -> None:
    if args.quick:
        args = dataclasses.replace(args, steps=min(args.steps, 150), views=10, width=192, height=144)
    t_all = time.perf_counter()
    rows, records = [], []
    with tempfile.TemporaryDirectory(prefix="bench-transients-") as tmp:
        root = Path(tmp)
        scenes = {"transients": _capture(root, "transients", args, 4 if not args.quick else 3),
                  "static": _capture(root, "static", args, 0)}  # fmt: skip
        runs = [("transients", "auto", 0.01), ("transients", "off", 0.01), ("transients", "on", 0.03),
                ("static", "auto", 0.01), ("static", "on", 0.01)]  # fmt: skip
        for scene, choice, lam in runs:
            run_dir = root / f"run-{scene}-{choice}-{lam}"
            notes: list[str] = []
            t0 = time.perf_counter()
            result = train(scenes[scene], run_dir, RunConfig(steps=args.steps, transients=choice, lambda_u=lam,
                                                             appearance="off", seed=args.seed),
                           on_note=notes.append)  # fmt: skip
            seconds = time.perf_counter() - t0
            metrics = evaluate_run(result)
            decision = next(n for n in notes if n.startswith("transients:"))
            scores = _static_scores(result, scenes[scene])
            masks = metrics.get("transient_masks", [])
            iou = float(np.mean([m["iou"] for m in masks])) if masks else None
            binary = float(np.mean([m["binary_share"] for m in masks])) if masks else None
            head = result.model.transient is not None
            rows.append([scene, choice, lam if head else "-", "on" if head else "off", scores["raw_psnr"],
                         scores["srgb_psnr"], iou if iou is not None else "-", binary if binary is not None else "-",
                         seconds])  # fmt: skip
            records.append({"scene": scene, "transients": choice, "lambda_u": lam, "head": head, "decision": decision,
                            **scores, "transient_mask_iou": iou, "transient_binary_share": binary,
                            "per_frame_masks": masks, "train_seconds": seconds,
                            "held_out": metrics["held_out"]})  # fmt: skip
            print(f"{scene} --transients {choice} (lambda_u {lam}): {decision}; static raw PSNR "
                  f"{scores['raw_psnr']:.2f} dB, {seconds:.0f} s", flush=True)  # fmt: skip
    header = ["scene", "--transients", "lambda_u", "head", "static raw PSNR", "static sRGB PSNR", "mask IoU",
              "binary share", "train+probe s"]  # fmt: skip
    print_table(f"transient head, fast preset, {args.steps} steps", header, rows)
    by = {(r["scene"], r["transients"], r["lambda_u"]): r for r in records}
    gain = by[("transients", "auto", 0.01)]["raw_psnr"] - by[("transients", "off", 0.01)]["raw_psnr"]
    cost = by[("static", "auto", 0.01)]["raw_psnr"] - by[("static", "on", 0.01)]["raw_psnr"]
    print(f"head on transients (auto) vs off: {gain:+.2f} dB raw; forcing it on the static scene costs {cost:.2f} dB raw")
    path = write_json("transients", {"args": dataclasses.asdict(args), "machine": machine(), "runs": records,
                                     "gain_db": gain, "static_cost_db": cost,
                                     "seconds": time.perf_counter() - t_all})  # fmt: skip
    print(f"wrote {path} in {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main(tyro.cli(Args))
