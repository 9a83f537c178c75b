"""Benchmark: object masks rendered for novel views (issue 8, "Masks").

A synthetic capture gets per-image masks of some of its objects from its own ground
truth (``rawnerf.synth.capture.write_object_masks``), is ingested with ``--masks``
and true poses, and the ``fast`` preset trains with the mask head the analysis adds.
For every held-out frame the rendered mask (probability >= 0.5) is scored against the
true one by IoU; the run without masks on the same capture shows what the head costs
in raw PSNR and time.

Defaults: the ``orbit`` capture (360 degrees around the tabletop) with the ``cube``
and ``ball`` masked, and the ``dark-room`` one with the ``table`` and ``globe``.

Run: ``.venv/bin/python -m bench.masks [--steps N] [--quick]`` (writes
bench/results/masks.json).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import tyro

from .common import machine, print_table, write_json

from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.outputs.evaluate import evaluate_run
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.loop import train
from rawnerf.synth.capture import make_capture, write_object_masks, write_true_poses
from rawnerf.synth.presets import preset_by_name

SCENES = {"orbit": ("cube", "ball"), "dark-room": ("table", "globe")}


@dataclasses.dataclass(frozen=True)
class Args:
    steps: int = 1000
    views: int = 24
    seed: int = 0
    quick: bool = False
    """Tiny captures and few steps: checks the bench runs, not the numbers."""


def main(args: Args) -> None:
    t_all = time.perf_counter()
    rows, records = [], []
    steps = min(args.steps, 150) if args.quick else args.steps
    with tempfile.TemporaryDirectory(prefix="bench-masks-") as tmp:
        root = Path(tmp)
        for scene, objects in SCENES.items():
            p = dataclasses.replace(preset_by_name(scene), views=10 if args.quick else args.views, test_views=0, jpeg=False)
            if args.quick:
                p = dataclasses.replace(p, width=192, height=144)
            capture = root / f"{scene}-capture"
            make_capture(capture, p, seed=args.seed)
            write_true_poses(capture)
            masks = write_object_masks(capture, objects)
            for label, mask_dir in (("with masks", masks), ("without masks", None)):
                dataset = root / f"{scene}-{label.replace(' ', '-')}"
                ingest(capture, dataset, IngestConfig(workers=2, holdout_every=8, poses="file", masks=mask_dir))
                t0 = time.perf_counter()
                result = train(dataset, root / f"run-{scene}-{label}", RunConfig(steps=steps, seed=args.seed,
                                                                                transients="off", appearance="off"))  # fmt: skip
                seconds = time.perf_counter() - t0
                h = evaluate_run(result)["held_out"]
                iou = h.get("mask_iou")
                rows.append([scene, " + ".join(objects), label, iou if iou is not None else "-", h["raw_psnr_vs_clean"], seconds])
                records.append({"scene": scene, "objects": list(objects), "masks": mask_dir is not None, "mask_iou": iou,
                                "raw_psnr_vs_clean": h["raw_psnr_vs_clean"], "train_seconds": seconds})  # fmt: skip
    print_table(f"object masks, fast preset, {steps} steps", ["scene", "objects", "run", "held-out IoU", "raw PSNR", "train s"], rows)
    path = write_json("masks", {"args": dataclasses.asdict(args), "machine": machine(), "runs": records,
                                "seconds": time.perf_counter() - t_all})  # fmt: skip
    print(f"wrote {path} in {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main(tyro.cli(Args))
