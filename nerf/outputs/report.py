"""After training: held-out metrics, plots and a contact sheet.

Held-out frames are rendered at the binned resolution and *exposed* like the frame
was (its relative exposure and learned calibration, clipped at white), so the
estimate and the frame's noisy raw are in the same units. Metrics per view
(:mod:`.metrics`):

- ``raw_psnr_vs_input``: linear raw PSNR after a per-channel affine fit, against the
  noisy held-out raw;
- ``srgb_psnr_vs_input`` / ``srgb_ssim_vs_input``: the RawNeRF sRGB protocol;
- where the capture has synthetic ground truth (a clean, noise-free raw of the same
  view), the same against it, plus the noisy input's own PSNR against it, which is
  the baseline a denoiser must beat.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...dataset.format import Dataset, Frame
from ...rawio import atomic_output, write_json
from ..model.camera import expose
from .metrics import raw_psnr, srgb_protocol

CleanLoader = Callable[[Frame], np.ndarray | None]


def exposed_render(
    rgb: np.ndarray,
    frame: Frame,
    calibration: np.ndarray,
    reference_group: int,
    *,
    site_rgb: np.ndarray | None = None,
    site_weights: Any = None,
    white: float | None = 1.0,
) -> np.ndarray:
    """(H, W, 3) rendered radiance -> the frame's expected raw values: the camera model the
    field was trained through (:func:`rawnerf.nerf.model.camera.expose`), clipped at ``white``
    (the model's; None: not clipped).

    With ``site_rgb`` (H, W, K, 3) per-site radiance and ``site_weights`` (K, 3), array-like
    (:class:`rawnerf.nerf.model.sites.SiteLayout` ``weights``), each site is clipped at white before
    binning, as the sensor clips; ``rgb`` is then unused.
    """
    seen = (np.float32(frame.relative_exposure), calibration, frame.exposure_group, reference_group, white)
    if site_rgb is None:
        return expose(np.asarray(rgb, np.float32), *seen)
    return np.einsum("hwkc,kc->hwc", expose(np.asarray(site_rgb, np.float32), *seen), np.asarray(site_weights, np.float32))


def rec709_from_raw(frame: Frame) -> np.ndarray:
    """(3, 3) float32 binned camera RGB -> linear Rec.709 of the frame (identity when it has no develop)."""
    if frame.develop is None:
        return np.eye(3, dtype=np.float32)
    return np.asarray(frame.develop.rec709_from_raw, np.float32)


def view_metrics(estimate: np.ndarray, noisy: np.ndarray, clean: np.ndarray | None, frame: Frame) -> dict[str, float]:
    """All metrics of one held-out view (see the module docstring)."""
    m = rec709_from_raw(frame)
    out = {"raw_psnr_vs_input": raw_psnr(estimate, noisy)}
    p = srgb_protocol(estimate, noisy, m)
    out["srgb_psnr_vs_input"], out["srgb_ssim_vs_input"] = p["psnr"], p["ssim"]
    if clean is not None:
        out["raw_psnr_vs_clean"] = raw_psnr(estimate, clean)
        out["input_raw_psnr_vs_clean"] = raw_psnr(noisy, clean)
        p = srgb_protocol(estimate, clean, m)
        out["srgb_psnr_vs_clean"], out["srgb_ssim_vs_clean"] = p["psnr"], p["ssim"]
        p = srgb_protocol(noisy, clean, m)
        out["input_srgb_psnr_vs_clean"] = p["psnr"]
    return out


def summarise(per_view: Sequence[dict[str, float]]) -> dict[str, float]:
    keys = sorted({k for v in per_view for k in v})
    return {k: float(np.mean([v[k] for v in per_view if k in v])) for k in keys}


def describe_held_out(h: dict[str, float]) -> list[str]:
    """People's lines for summarised held-out metrics (see :func:`summarise`)."""
    if not h:
        return ["no held-out views to score"]
    lines = [f"held-out raw PSNR vs the noisy inputs: {h['raw_psnr_vs_input']:.2f} dB (sRGB {h['srgb_psnr_vs_input']:.2f} dB)"]
    if "scene_opacity" in h:
        lines.append(f"held-out opacity {h['opacity']:.3f}, of which surfaces in front of the far end "
                     f"{h['scene_opacity']:.3f} (the rest is background)")  # fmt: skip
    if "mask_iou" in h:
        lines.append(f"held-out object mask IoU: {h['mask_iou']:.3f}")
    if "raw_psnr_vs_clean" in h:
        lines.append(
            f"held-out raw PSNR vs the clean ground truth: {h['raw_psnr_vs_clean']:.2f} dB "
            f"(the noisy input itself: {h['input_raw_psnr_vs_clean']:.2f} dB); "
            f"sRGB {h['srgb_psnr_vs_clean']:.2f} dB (noisy input {h['input_srgb_psnr_vs_clean']:.2f} dB)"
        )
    return lines


def write_plots(plots: Path, history: Sequence[Any]) -> list[Path]:
    """``plots``/loss.png and psnr.png: the training batch's loss and PSNR over time
    (``history``: the run's :class:`rawnerf.nerf.training.rundir.LogLine` s)."""
    plt = pyplot()

    plots.mkdir(parents=True, exist_ok=True)
    paths = []
    if history:
        t = [h.elapsed_s for h in history]
        fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
        ax.semilogy(t, [h.loss for h in history])
        ax.set_xlabel("seconds")
        ax.set_ylabel("raw loss (train batch)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(save_figure(fig, plots / "loss.png"))
        fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
        ax.plot(t, [h.psnr for h in history], label="train batch (vs noisy)")
        ax.set_xlabel("seconds")
        ax.set_ylabel("PSNR (dB)")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(save_figure(fig, plots / "psnr.png"))
    return paths


def pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """Writes ``fig`` to ``path`` under a temporary name, renames it into place and closes it."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp)
    pyplot().close(fig)
    return path


def _inverse_depth(depth: np.ndarray) -> np.ndarray:
    # NaN (no surface) counts as far away.
    return 1.0 / np.maximum(np.nan_to_num(depth.astype(np.float64), nan=1e6), 1e-6)


def inverse_depth_range(depth: np.ndarray) -> tuple[float, float]:
    """The 1st and 99th percentiles of (H, W) depth's inverse: the robust range :func:`depth_to_colour`
    spans, measured once so that several views share one colour scale."""
    inv = _inverse_depth(depth)
    return float(np.percentile(inv, 1)), float(np.percentile(inv, 99))


def depth_to_colour(depth: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) uint8 turbo colours, near = warm (inverse depth, robust range)."""
    import matplotlib

    inv = _inverse_depth(depth)
    if lo is None or hi is None:
        auto_lo, auto_hi = inverse_depth_range(depth)
        lo, hi = auto_lo if lo is None else lo, auto_hi if hi is None else hi
    x = np.clip((inv - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return (matplotlib.colormaps["turbo"](x)[..., :3] * 255.0 + 0.5).astype(np.uint8)


def write_contact_sheet(path: Path, rows: Sequence[Sequence[np.ndarray]], labels: Sequence[str]) -> Path:
    """A grid of (H, W, 3) uint8 tiles, one row per view, with column labels."""
    plt = pyplot()

    n, m = len(rows), len(rows[0])
    h, w = rows[0][0].shape[:2]
    fig, axes = plt.subplots(n, m, figsize=(m * w / 100 * 1.5, n * h / 100 * 1.5 + 0.3), dpi=100, squeeze=False)
    for i, row in enumerate(rows):
        for j, tile in enumerate(row):
            ax = axes[i][j]
            ax.imshow(tile)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(labels[j], fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)


def write_metrics(path: Path, payload: dict[str, Any]) -> Path:
    """``payload`` as ``path`` (a run's metrics.json), atomically; a view that failed may score NaN."""
    write_json(path, payload, allow_nan=True)
    return path


@dataclasses.dataclass(frozen=True)
class HeldOut:
    """The test frames of a dataset with their noisy raws (and clean truth where known)."""

    indices: tuple[int, ...]
    noisy: tuple[np.ndarray, ...]
    clean: tuple[np.ndarray | None, ...]


def held_out(dataset: Dataset, clean_loader: CleanLoader) -> HeldOut:
    idx = tuple(dataset.indices("test"))
    noisy = tuple(np.asarray(dataset.images[i], np.float32) for i in idx)
    clean = tuple(clean_loader(dataset.frames[i]) for i in idx)
    return HeldOut(indices=idx, noisy=noisy, clean=clean)
