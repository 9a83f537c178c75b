"""Benchmark: how far raw PSNR on ``dark-room`` can go, measured on the clean truth itself.

Issues 6 and 17 ask held-out renders to beat the noisy input by 10 dB raw PSNR,
and the best classical denoiser. This bench measures what any reconstruction is
up against on that capture, with no model in the loop:

- **noisy**: the held-out noisy binned raw against its clean truth;
- **oracle blur**: the clean truth itself, blurred by a Gaussian of sigma px. A
  radiance field renders through trilinear cells and a finite sample spacing, so it
  is at best somewhat soft: the score of a sigma = 0.5 px blur is an upper bound
  for a reconstruction about that sharp;
- **averaged noise**: the clean truth plus the noise of one view divided by
  sqrt(N) (the ideal of N-view averaging with perfect geometry);
- **NLM**: scikit-image non-local means of the noisy view, ``h`` tuned by an
  oracle (as ``bench/train.py`` does);
- **BM3D**: the ``bm3d`` package on the noisy view through a variance-stabilising
  (generalised Anscombe) transform of its oracle-fitted noise model, strength
  tuned by an oracle: the strongest classical single-image anchor (needs the
  ``bench`` extra);
- **blur the targets allow**: the widest Gaussian blur of the clean truth that
  still scores each of the issue's targets (noisy + 10 dB, NLM + 2 dB), found by
  bisection: a reconstruction must be at least that sharp, and noise-free, to
  meet it. Below about 0.5 px a Gaussian sampled on the pixel grid is mostly its
  centre tap, so the table also gives the share of each pixel's light that such a
  blur moves onto its neighbours.

Each is scored as raw PSNR after the per-channel affine fit (white = 1), over all
pixels and split into the dark pixels (every channel of the truth below 0.2,
about 94 % of them) and the bright ones (lamps, window), with the bright pixels'
share of the squared error.

With ``--run RUN`` (a ``rawnerf-train`` run on a ``rawnerf-synth`` capture) it also
scores that run's renders the same way, on its held-out views *and* on a few of its
training views: a model whose training views score no better than its held-out ones
is limited by how well it fits, not by how it generalises to new views.

Run: ``.venv/bin/python -m bench.ceiling [--run RUN]`` (about a minute, plus a few
seconds a rendered view). Writes ``bench/results/ceiling.json``.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import tyro
from scipy.ndimage import gaussian_filter

from .common import print_table, write_json
from .scoring import BM3D_SIGMA_GRID, NLM_H_GRID, denoise_bm3d_oracle, denoise_nlm_oracle
from rawnerf.dataset.format import load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.outputs.evaluate import synthetic_clean_loader
from rawnerf.nerf.outputs.metrics import affine_fit, psnr
from rawnerf.nerf.outputs.report import held_out
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.presets import preset_by_name

DARK = 0.2


@dataclasses.dataclass(frozen=True)
class Args:
    run: Path | None = None
    """A trained run to score too (held-out and training views)."""
    train_views: int = 3
    """How many of the run's training views to render."""
    nlm_h: tuple[float, ...] = NLM_H_GRID
    """NLM strengths tried, as multiples of the view's true RMS noise."""
    bm3d_sigma: tuple[float, ...] = BM3D_SIGMA_GRID
    """BM3D strengths tried, in units of the stabilised noise's std."""


def scores(estimate: np.ndarray, clean: np.ndarray) -> dict[str, float]:
    """Raw PSNR over all, dark and bright pixels of (H, W, 3) images, and the bright error share."""
    fitted = affine_fit(estimate, clean)
    dark = np.max(clean, axis=-1) < DARK
    err = np.sum(np.square(fitted - clean), axis=-1)
    return {
        "all": psnr(fitted, clean),
        "dark": psnr(fitted[dark], clean[dark]),
        "bright": psnr(fitted[~dark], clean[~dark]),
        "bright_share": float(err[~dark].sum() / max(err.sum(), 1e-30)),
    }


def blur(img: np.ndarray, sigma: float) -> np.ndarray:
    return np.stack([gaussian_filter(img[..., c], sigma) for c in range(3)], axis=-1)


def light_moved(sigma: float) -> float:
    """Share of a pixel's light that :func:`blur` of ``sigma`` px moves off the pixel (0 to 1).

    scipy samples the Gaussian at integer offsets out to ``int(4 sigma + 0.5)`` and
    normalises the taps; in 2-D the centre keeps the square of the 1-D centre tap.
    """
    radius = int(4.0 * sigma + 0.5)
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / max(sigma, 1e-12)) ** 2)
    return float(1.0 - (taps[radius] / taps.sum()) ** 2)


def widest_blur_scoring(cleans: list[np.ndarray], target_db: float, steps: int = 24) -> float:
    """Largest sigma (px) whose blurred truths still score ``target_db`` on average (bisection).

    The score falls monotonically as sigma grows, so bisection on [0, 2] px finds
    where it crosses the target; 24 halvings leave an interval of about 1e-7 px.
    """

    def mean_score(sigma: float) -> float:
        return float(np.mean([scores(blur(c, sigma), c)["all"] for c in cleans]))

    lo, hi = 0.0, 2.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mean_score(mid) >= target_db else (lo, mid)
    return lo


def run_scores(run_dir: Path, train_views: int) -> dict[str, dict[str, float]]:
    """Mean :func:`scores` of a trained run's renders on its held-out and first training views."""
    from rawnerf.nerf.outputs.report import exposed_render
    from rawnerf.nerf.outputs.views import renderer_for
    from rawnerf.nerf.training.rundir import load_run

    run = load_run(run_dir)
    dataset = run.dataset
    clean_of = synthetic_clean_loader(dataset)
    render = renderer_for(run)
    ref = dataset.manifest.exposure.reference_group
    out: dict[str, dict[str, float]] = {}
    for split, indices in (("held-out", dataset.indices("test")), ("training", dataset.indices("train")[:train_views])):
        rows = []
        for i in indices:
            frame = dataset.frames[i]
            clean = clean_of(frame)
            if clean is None:
                raise SystemExit(f"{run_dir}: its dataset has no synthetic clean truth for {frame.name}")
            r = render(run.field_params, dataset.world_from_cam()[i])
            est = exposed_render(r["rgb"], frame, run.calibration, ref, site_rgb=r.get("site_rgb"),
                                 site_weights=run.model.sites.weights)  # fmt: skip
            rows.append(scores(est, clean))
        if rows:
            out[f"run, {split} views ({len(rows)})"] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    return out


def main(args: Args) -> None:
    with tempfile.TemporaryDirectory(prefix="bench-ceiling-") as tmp:
        root = Path(tmp)
        p = dataclasses.replace(preset_by_name("dark-room"), test_views=0, jpeg=False)
        make_capture(root / "capture", p, seed=0)
        write_true_poses(root / "capture")
        ingest(root / "capture", root / "dataset", IngestConfig(workers=2, holdout_every=8, poses="file"))
        dataset = load_dataset(root / "dataset")
        held = held_out(dataset, synthetic_clean_loader(dataset))
        n_train = len(dataset.indices("train"))
        rows: dict[str, list[dict[str, float]]] = {}
        cleans: list[np.ndarray] = []
        for noisy, clean in zip(held.noisy, held.clean):
            assert clean is not None
            cleans.append(np.array(clean))
            cases = {"noisy input": noisy, "NLM (oracle h)": denoise_nlm_oracle(noisy, clean, args.nlm_h)[0],
                     "BM3D + Anscombe (oracle sigma)": denoise_bm3d_oracle(noisy, clean, args.bm3d_sigma)[0]}
            for sigma in (0.5, 0.75, 1.0):
                cases[f"oracle blur sigma {sigma} px"] = blur(clean, sigma)
            cases[f"noise / sqrt({n_train}) (ideal averaging)"] = clean + (noisy - clean) / np.sqrt(n_train)
            for name, est in cases.items():
                rows.setdefault(name, []).append(scores(est, clean))
    table = {name: {k: float(np.mean([r[k] for r in rs])) for k in rs[0]} for name, rs in rows.items()}
    if args.run is not None:
        table.update(run_scores(args.run, args.train_views))
    noisy = table["noisy input"]["all"]
    targets = {"noisy + 10 dB": noisy + 10, "NLM + 2 dB": table["NLM (oracle h)"]["all"] + 2,
               "BM3D": table["BM3D + Anscombe (oracle sigma)"]["all"]}
    widest = {name: widest_blur_scoring(cleans, db) for name, db in targets.items()}
    print_table(
        "dark-room held-out views: raw PSNR (dB) against the clean truth",
        ["estimate", "raw PSNR", "dark px", "bright px", "bright share of error"],
        [[n, f"{t['all']:.2f}", f"{t['dark']:.2f}", f"{t['bright']:.2f}", f"{t['bright_share']:.2f}"] for n, t in table.items()],
    )
    print_table(
        "targets (issues 6 and 17) and the widest blur of the clean truth (no noise at all) that meets each",
        ["target", "raw PSNR", "widest blur sigma px", "light moved off each pixel"],
        [[name, f"{db:.2f}", f"{widest[name]:.3f}", f"{light_moved(widest[name]):.1%}"] for name, db in targets.items()],
    )
    write_json("ceiling", {"views": len(held.indices), "train_views": n_train, "scores": table, "target_raw_psnr": noisy + 10,
                           "targets_db": targets, "widest_blur_sigma_px": widest,
                           "light_moved_by_widest_blur": {k: light_moved(v) for k, v in widest.items()},
                           "light_moved_by_blur": {str(s): light_moved(s) for s in (0.5, 0.75, 1.0)},
                           "run": None if args.run is None else str(args.run)})  # fmt: skip


if __name__ == "__main__":
    main(tyro.cli(Args))
