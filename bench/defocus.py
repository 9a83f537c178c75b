"""Benchmark: synthetic defocus of a trained run against the synthetic thin-lens truth (issue 20).

A small ``dark-room`` capture (forward-facing, NDC) is made and ingested with its
true poses (every 8th frame held out), the ``fast`` preset trained for a few
hundred steps, and each held-out view rendered through one thin lens by every
mode of ``rawnerf-develop RUN --aperture``:

- **rays, S = 8 / 16 / 32**: the field traced through S lens points a pixel,
  averaged in linear HDR (:func:`rawnerf.nerf.model.images.make_image_renderer` with a lens);
- **preview**: the pinhole render blurred by its own depth
  (:func:`rawnerf.nerf.outputs.defocus.defocus_preview`);
- **pinhole**: no defocus at all (what every mode must beat).

The lens: focused at the median true depth of each view's centre (what auto-focus
picks on a perfect depth map), its radius chosen so the largest circle of
confusion of the view's 1-99 % depth range is ``--blur-px`` binned pixels; given
in metres for the synthetic truth and converted into the dataset's scene units by
the manifest's normalisation scale (:func:`rawnerf.nerf.outputs.defocus.scene_lens`).

Two scores per mode, linear PSNR (dB) of camera RGB, both images scaled by one
gain that puts the truth's 97th percentile at 1 (the dark room's mean signal is a
few % of white: unscaled, every error would look small) and clipped there, as an
exposure that lets the highlights clip records them:

- **vs truth**: against :func:`rawnerf.synth.capture.defocus_truth`, the scene
  itself through the lens (``--truth-samples`` rays a site, the capture's own site
  footprints and PSF), static scene at the reference exposure: field error and
  defocus-method error together;
- **vs field**: against the same run traced through the lens with
  ``--reference-samples`` rays a pixel: the defocus method's error alone.

``s/view`` is the median of interleaved rounds on the first held-out view, after a
warm-up render (jit compilation not counted). The notes under the table give the
pinhole render's PSNR against the pinhole truth (the field's own error), and the
preview of the truth's own pinhole image and depth against the thin-lens truth
(the preview's error with a perfect field).

Run: ``.venv/bin/python -m bench.defocus`` (about 6 minutes on 2 cores);
``--workdir DIR`` keeps (and on a second call reuses) the capture and the run.
Writes ``bench/results/defocus.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .common import print_table, time_interleaved, write_json
from .scoring import make_dataset
from rawnerf.dataset.format import load_dataset
from rawnerf.nerf.model.images import make_image_renderer
from rawnerf.nerf.model.lens import ThinLens
from rawnerf.nerf.outputs.defocus import autofocus_depth, circle_of_confusion, defocus_preview, depth_span, scene_lens
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.loop import train
from rawnerf.nerf.training.rundir import is_run_dir, load_run
from rawnerf.rawio import read_exr
from rawnerf.synth.capture import defocus_truth, plan_capture
from rawnerf.synth.files import capture_files
from rawnerf.synth.presets import preset_by_name


@dataclasses.dataclass(frozen=True)
class Settings:
    preset: str = "dark-room"
    views: int = 16
    width: int = 160  # mosaic; binned renders are half
    steps: int = 400
    seed: int = 0
    blur_px: float = 4.0  # largest circle-of-confusion radius, binned pixels
    samples: tuple[int, ...] = (8, 16, 32)
    reference_samples: int = 64
    truth_samples: int = 64
    rounds: int = 2
    max_views: int = 2


def psnr(a: np.ndarray, b: np.ndarray, gain: float) -> float:
    """Linear PSNR (dB, peak 1) of two camera-RGB images, each times ``gain`` and clipped at 1 first."""
    mse = float(np.mean((np.minimum(a * gain, 1.0) - np.minimum(b * gain, 1.0)) ** 2, dtype=np.float64))
    return 10.0 * np.log10(1.0 / max(mse, 1e-20))


def exposure_gain(truth: np.ndarray) -> float:
    """The gain that maps the 97th percentile of an image's values to 1."""
    return float(1.0 / max(np.percentile(truth, 97.0), 1e-6))


def prepare(s: Settings, root: Path) -> tuple[Any, Any, float]:
    """The trained run (made, or read back from ``root/run``), the capture's plan and the seconds spent."""
    t0 = time.perf_counter()
    dataset_dir = root / "dataset_file"  # make_dataset's name for true poses
    if not dataset_dir.is_dir():
        dataset_dir, _ = make_dataset(root, s.views, s.width, s.seed, "file", scene=s.preset)
    run_dir = root / "run"
    if is_run_dir(run_dir):
        run = load_run(run_dir)
    else:
        run = train(dataset_dir, run_dir, RunConfig(preset="fast", steps=s.steps, checkpoint_every=s.steps))
    # The capture make_dataset made, planned again (same preset, same seed: same cameras).
    p = dataclasses.replace(preset_by_name(s.preset), views=s.views, test_views=0, width=s.width,
                            height=s.width * 3 // 4, jpeg=False)  # fmt: skip
    return run, plan_capture(p, s.seed), time.perf_counter() - t0


def view_lens(depth_m: np.ndarray, fx: float, s: Settings) -> ThinLens:
    """Focus on the centre's median true depth; the radius that blurs the depth range to ``blur_px``."""
    focus = autofocus_depth(depth_m)
    near, far = depth_span(depth_m)
    unit = circle_of_confusion(np.array([near, far]), ThinLens(focus, 1.0, 1), fx)
    return ThinLens(focus, float(s.blur_px / np.max(np.abs(unit))), s.truth_samples)


def run_bench(s: Settings, root: Path) -> dict[str, Any]:
    run, plan, prep_s = prepare(s, root)
    dataset = load_dataset(run.dataset.root)
    norm = dataset.manifest.scene.normalisation
    intr = run.space.intrinsics
    files = capture_files(dataset.manifest.capture)
    by_name = {f.name: f for f in plan.frames}
    held = dataset.indices("test")[: s.max_views]
    poses = dataset.world_from_cam()
    pinhole = make_image_renderer(run.model, run.space)
    field = run.field_params
    modes = [f"rays S={n}" for n in s.samples] + ["preview", "pinhole"]
    scores: dict[str, dict[str, list[float]]] = {m: {"truth": [], "field": []} for m in modes}
    per_view, timing = [], {}
    times = {"prepare_s": prep_s, "truth_s": 0.0, "reference_s": 0.0}
    lens_renderers: dict[int, Any] = {}
    for k, i in enumerate(held):
        frame = dataset.frames[i]
        truth_depth = read_exr(files.view(frame.name).depth_z)[0][..., 0]
        lens_m = view_lens(truth_depth, intr.fx, s)
        lens = scene_lens(lens_m, norm)  # type: ignore[arg-type]
        t0 = time.perf_counter()
        truth = defocus_truth(plan, by_name[frame.name], lens_m)
        sharp_truth = defocus_truth(plan, by_name[frame.name], dataclasses.replace(lens_m, aperture_radius=0.0))
        times["truth_s"] += time.perf_counter() - t0
        pose = poses[i]

        def lens_render(n: int, lens: ThinLens = lens, pose: np.ndarray = pose) -> np.ndarray:
            if n not in lens_renderers:
                lens_renderers[n] = make_image_renderer(run.model, run.space, lens=dataclasses.replace(lens, samples=n))
            return lens_renderers[n](field, pose, dataclasses.replace(lens, samples=n))["rgb"]

        def preview(pose: np.ndarray = pose, lens: ThinLens = lens) -> np.ndarray:
            out = pinhole(field, pose)
            return defocus_preview(out["rgb"], out["depth"], lens, intr)

        t0 = time.perf_counter()
        reference = lens_render(s.reference_samples)
        times["reference_s"] += time.perf_counter() - t0
        sharp = pinhole(field, pose)["rgb"]
        images = {**{f"rays S={n}": lens_render(n) for n in s.samples}, "preview": preview(), "pinhole": sharp}
        gain = exposure_gain(truth)
        for m, img in images.items():
            scores[m]["truth"].append(psnr(img, truth, gain))
            scores[m]["field"].append(psnr(img, reference, gain))
        per_view.append({"name": frame.name, "focus_distance_m": lens_m.focus_distance, "aperture_radius_m": lens_m.aperture_radius,
                         "focus_distance": lens.focus_distance, "aperture_radius": lens.aperture_radius,
                         "gain": gain, "field_psnr_pinhole": psnr(sharp, sharp_truth, gain),
                         "truth_pinhole_psnr": psnr(sharp_truth, truth, gain),
                         "truth_preview_psnr": psnr(defocus_preview(sharp_truth, truth_depth * norm.scale, lens, intr), truth, gain),  # type: ignore[union-attr]
                         "reference_psnr_vs_truth": psnr(reference, truth, gain),
                         "psnr": {m: {"truth": scores[m]["truth"][-1], "field": scores[m]["field"][-1]} for m in modes}})  # fmt: skip
        if k == 0:
            variants = {f"rays S={n}": (lambda n=n: lens_render(n)) for n in s.samples}
            variants["preview"] = preview
            variants["pinhole"] = lambda: pinhole(field, pose)
            timing = time_interleaved(variants, rounds=s.rounds, warmup=0)
    summary = {m: {"psnr_truth": float(np.mean(scores[m]["truth"])), "psnr_field": float(np.mean(scores[m]["field"])),
                   "s_per_view": timing[m]["median_s"]} for m in modes}  # fmt: skip
    return {"image_size": [intr.width, intr.height], "sites": run.model.sites.count, "steps": run.step,
            "parameterisation": run.space.parameterisation, "scene_scale": norm.scale,  # type: ignore[union-attr]
            "summary": summary, "timing": timing, "per_view": per_view, "times": times}  # fmt: skip


def parse_args(argv: list[str] | None = None) -> tuple[Settings, Path | None]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = Settings()
    ap.add_argument("--preset", default=d.preset, help="synthetic capture preset")
    ap.add_argument("--views", type=int, default=d.views, help="frames of the capture")
    ap.add_argument("--width", type=int, default=d.width, help="mosaic width (height 3/4 of it)")
    ap.add_argument("--steps", type=int, default=d.steps, help="training steps of the fast preset")
    ap.add_argument("--blur-px", type=float, default=d.blur_px, help="largest circle-of-confusion radius, binned px")
    ap.add_argument("--samples", type=int, nargs="+", default=list(d.samples), help="lens rays per pixel of the rays modes")
    ap.add_argument("--reference-samples", type=int, default=d.reference_samples, help="lens rays of the field's reference")
    ap.add_argument("--truth-samples", type=int, default=d.truth_samples, help="lens rays per site of the synthetic truth")
    ap.add_argument("--rounds", type=int, default=d.rounds, help="timing rounds")
    ap.add_argument("--max-views", type=int, default=d.max_views, help="held-out views scored")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the capture and run here (reused when present)")
    a = ap.parse_args(argv)
    s = Settings(preset=a.preset, views=a.views, width=a.width, steps=a.steps, blur_px=a.blur_px, samples=tuple(a.samples),
                 reference_samples=a.reference_samples, truth_samples=a.truth_samples, rounds=a.rounds,
                 max_views=a.max_views)  # fmt: skip
    return s, a.workdir


def main(argv: list[str] | None = None) -> None:
    s, workdir = parse_args(argv)
    t_start = time.perf_counter()
    if workdir is not None:
        workdir.mkdir(parents=True, exist_ok=True)
        result = run_bench(s, workdir)
    else:
        with tempfile.TemporaryDirectory(prefix="bench-defocus-") as tmp:
            result = run_bench(s, Path(tmp))
    rows = [[m, v["psnr_truth"], v["psnr_field"], v["s_per_view"]] for m, v in result["summary"].items()]
    w, h = result["image_size"]
    print_table(f"defocus of {len(result['per_view'])} held-out {w}x{h} views ({result['sites']} site rays a pixel), "
                f"largest blur radius {s.blur_px:g} px: linear PSNR (truth's 97th percentile at 1, clipped)",
                ["mode", "PSNR vs truth dB", f"PSNR vs field S={s.reference_samples} dB", "s/view"], rows)  # fmt: skip
    pv = result["per_view"]
    print(f"the preview on the truth's own pinhole image and depth (no field error): "
          f"{np.mean([v['truth_preview_psnr'] for v in pv]):.2f} dB vs truth, the true pinhole image "
          f"{np.mean([v['truth_pinhole_psnr'] for v in pv]):.2f} dB")
    print(f"{s.preset}: {result['parameterisation']}, fast preset {result['steps']} steps; field error: pinhole render vs "
          f"pinhole truth {np.mean([v['field_psnr_pinhole'] for v in pv]):.2f} dB; field through S={s.reference_samples} "
          f"vs thin-lens truth {np.mean([v['reference_psnr_vs_truth'] for v in pv]):.2f} dB; lens radius "
          f"{np.mean([v['aperture_radius_m'] for v in pv]):.3f} m, focus {np.mean([v['focus_distance_m'] for v in pv]):.2f} m "
          f"(x {result['scene_scale']:.3f} into scene units)")  # fmt: skip
    total = time.perf_counter() - t_start
    print(f"total {total:.0f} s (prepare {result['times']['prepare_s']:.0f} s, truth {result['times']['truth_s']:.0f} s)")
    write_json("defocus", {"settings": dataclasses.asdict(s), "devices": [str(d) for d in jax.devices()],
                           "result": result, "total_s": total})  # fmt: skip


if __name__ == "__main__":
    main()
