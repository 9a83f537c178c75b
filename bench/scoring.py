"""Shared pieces of the training benchmarks: synthetic captures, held-out pixel samples, scores, baselines.

Every training benchmark (``bench/train.py``, ``bench/tradeoff.py``) scores methods
the same way, so their numbers compare:

- **Capture**: a :mod:`rawnerf.synth` capture ingested with its *true* poses and
  depth bounds (a ``transforms.json`` beside the raws), so pose error does not
  confound the comparison of models. Every ``holdout_every``-th frame is held out;
  its clean, noise-free binned raw (the synthetic ground truth) is the reference
  of every metric.
- **Sampled pixels**: a full-image render of the slow models takes minutes a view
  here, so methods are scored on a fixed random sample of held-out pixels (inside
  the sRGB protocol's crop border), the same for every method: raw PSNR (linear,
  white = 1) after one per-channel affine fit over the sample, and sRGB PSNR of
  the developed, 8-bit-quantised sample (the RawNeRF protocol's 97th-percentile
  exposure of the clean view).
- **Baselines** on the noisy held-out binned raws: the input itself, and
  scikit-image non-local means tuned by an oracle: ``h`` picked per view from a
  grid (multiples of the true RMS noise, noisy - clean) by the best PSNR against
  the clean truth, once on the linear raw and once on the developed sRGB image.

Shapes: K held-out views of (H, W, 3) float32 binned camera RGB; N sampled pixels.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rawnerf.nerf.model.camera import expose
from rawnerf.dataset.format import Dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.isp.stages import linear_to_srgb
from rawnerf.nerf.outputs.evaluate import synthetic_clean_loader
from rawnerf.nerf.outputs.metrics import affine_fit, psnr, raw_psnr, srgb_protocol
from rawnerf.nerf.model.rays import pixel_rays
from rawnerf.nerf.outputs.report import held_out, rec709_from_raw
from rawnerf.poses.cameras import Intrinsics
from rawnerf.synth.capture import make_capture, write_true_poses
from rawnerf.synth.presets import preset_by_name
from rawnerf.dataset.manifest import Frame

CROP = 16  # the sRGB protocol's border crop, px
DARK = 0.2  # "dark" sampled pixels: every channel of the clean truth below this (raw, white = 1)


def log(msg: str) -> None:
    """A progress line with the time and the 1-minute load average (timings swing with it)."""
    print(f"[{time.strftime('%H:%M:%S')} load {os.getloadavg()[0]:.1f}] {msg}", flush=True)


@dataclasses.dataclass(frozen=True)
class HeldOutSet:
    """The held-out views and the fixed pixel sample every method is scored on.

    ``noisy``/``clean``: K views of (H, W, 3) float32 binned raw; ``rec709``:
    (K, 3, 3) float32 develop matrices; ``gains``: (K,) the protocol's exposure
    (1 / 97th percentile of the developed clean view); ``view``, ``v``, ``u``: (N,)
    int view index, row and column of the sampled pixels.
    """

    indices: tuple[int, ...]
    frames: tuple[Frame, ...]
    poses: np.ndarray
    noisy: np.ndarray
    clean: np.ndarray
    rec709: np.ndarray
    gains: np.ndarray
    view: np.ndarray
    v: np.ndarray
    u: np.ndarray

    def sample(self, images: np.ndarray) -> np.ndarray:
        """(K, H, W, 3) -> (N, 3) at the sampled pixels."""
        return images[self.view, self.v, self.u]


# --- capture ------------------------------------------------------------------------------------


def make_dataset(
    root: Path,
    views: int,
    width: int,
    seed: int,
    poses: str,
    *,
    scene: str = "dark-room",
    jpeg: bool = False,
    holdout_every: int = 8,
    **changes: Any,
) -> tuple[Path, float]:
    """A ``scene`` capture under ``root/capture`` (made once) ingested into ``root/dataset_<poses>``.

    ``width`` is the mosaic width (the height is 3/4 of it); ``changes`` replace
    more fields of the capture preset (``iso``, ``shutter_s``, ...). The capture's
    ``transforms.json`` holds the true poses and near/far bounds; ``poses="sfm"``
    ignores it and solves the poses from the raws instead. Returns the dataset and
    the seconds the capture (if made) and the ingest took.
    """
    capture = root / "capture"
    t0 = time.perf_counter()
    if not capture.is_dir():
        fields = {"views": views, "test_views": 0, "width": width, "height": width * 3 // 4, "jpeg": jpeg, **changes}
        p = dataclasses.replace(preset_by_name(scene), **fields)
        make_capture(capture, p, seed=seed)
        write_true_poses(capture)
    out = root / f"dataset_{poses}"
    ingest(capture, out, IngestConfig(workers=2, holdout_every=holdout_every, poses=poses))  # type: ignore[arg-type]
    return out, time.perf_counter() - t0


def held_out_set(dataset: Dataset, pixels: int, seed: int) -> HeldOutSet:
    """The dataset's held-out views with their clean truth, and ``pixels`` sampled pixels (seeded)."""
    held = held_out(dataset, synthetic_clean_loader(dataset))
    if not held.indices or any(c is None for c in held.clean):
        raise SystemExit(f"{dataset.root}: no held-out views with synthetic ground truth")
    clean = np.stack(held.clean)  # type: ignore[arg-type]
    frames = tuple(dataset.frames[i] for i in held.indices)
    rec709 = np.stack([rec709_from_raw(f) for f in frames])
    gains = np.array([1.0 / np.percentile(c @ m.T, 97.0) for c, m in zip(clean, rec709)], np.float32)
    k, h, w = clean.shape[:3]
    crop = CROP if min(h, w) > 4 * CROP else 0
    rng = np.random.default_rng(seed)
    return HeldOutSet(
        indices=held.indices,
        frames=frames,
        poses=dataset.world_from_cam()[list(held.indices)],
        noisy=np.stack(held.noisy),
        clean=clean,
        rec709=rec709,
        gains=gains,
        view=rng.integers(0, k, pixels),
        v=rng.integers(crop, h - crop, pixels),
        u=rng.integers(crop, w - crop, pixels),
    )


# --- scoring ------------------------------------------------------------------------------------


def develop_sample(lin: np.ndarray, m: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """(N, 3) camera RGB -> 8-bit-quantised sRGB in [0, 1], per-pixel matrix (N, 3, 3) and gain (N,)."""
    out = np.clip(np.einsum("nij,nj->ni", m, lin) * gain[:, None], 0.0, 1.0).astype(np.float32)
    return np.round(np.asarray(linear_to_srgb(out)) * 255.0) / 255.0


def sample_scores(estimate: np.ndarray, held: HeldOutSet) -> dict[str, float]:
    """Raw and sRGB PSNR of (N, 3) estimates at the sampled pixels against the clean truth.

    ``raw_psnr_dark`` is the raw PSNR over the dark pixels only (see ``DARK``): the
    few bright lamps and window otherwise dominate a linear-space error.
    """
    clean = held.sample(held.clean)
    fitted = affine_fit(estimate, clean)
    m, g = held.rec709[held.view], held.gains[held.view]
    dark = np.max(clean, axis=-1) < DARK
    return {
        "raw_psnr": psnr(fitted, clean),
        "raw_psnr_dark": psnr(fitted[dark], clean[dark]) if dark.any() else float("nan"),
        "srgb_psnr": psnr(develop_sample(fitted, m, g), develop_sample(clean, m, g)),
    }


def exposed_sample(rgb: np.ndarray, held: HeldOutSet, calibration: np.ndarray, reference_group: int) -> np.ndarray:
    """(N, 3) radiance -> each sampled pixel's frame's expected raw, clipped at white (the library's camera model)."""
    exposure = np.array([f.relative_exposure for f in held.frames], np.float32)[held.view]
    group = np.array([f.exposure_group for f in held.frames], np.int32)[held.view]
    return expose(np.asarray(rgb, np.float32), exposure, calibration, group, reference_group)


def make_sample_renderer(
    render_fn: Callable[[Any, jnp.ndarray, jnp.ndarray], jnp.ndarray],
    held: HeldOutSet,
    intrinsics: Intrinsics,
    chunk: int,
    sites: Any = None,
):
    """``render(field_params) -> (N, 3)`` radiance at the sampled pixels; ``render_fn(params, o, d)``.

    ``sites``: the model's :class:`rawnerf.nerf.model.sites.SiteLayout`; each pixel is then
    rendered as one ray per site and binned, as the model was trained.
    """
    u, v = jnp.asarray(held.u, jnp.float32), jnp.asarray(held.v, jnp.float32)
    k = 1 if sites is None else sites.count
    if sites is not None:
        u, v = sites.site_coordinates(u, v)
    o, d = pixel_rays(intrinsics, jnp.asarray(np.repeat(held.poses[held.view], k, axis=0)), u, v)
    n = o.shape[0]
    pad = (-n) % chunk
    o = jnp.concatenate([o, jnp.broadcast_to(o[:1], (pad, 3))])
    d = jnp.concatenate([d, jnp.broadcast_to(d[:1], (pad, 3))])
    fn = jax.jit(render_fn)

    def render(params: Any) -> np.ndarray:
        parts = [np.asarray(fn(params, o[s : s + chunk], d[s : s + chunk])) for s in range(0, o.shape[0], chunk)]
        rgb = np.concatenate(parts)[:n]
        return rgb if sites is None else np.asarray(sites.bin(jnp.asarray(rgb.reshape(-1, k, 3))))

    return render


# --- baselines ----------------------------------------------------------------------------------


NLM_H_GRID = (0.3, 0.5, 0.7, 0.9, 1.1, 1.4, 1.8)
"""NLM strengths the baselines try, as multiples of the view's true RMS noise."""


def _nlm(image: np.ndarray, h: float, sigma: float) -> np.ndarray:
    from skimage.restoration import denoise_nl_means

    out = denoise_nl_means(image, h=h, sigma=sigma, patch_size=5, patch_distance=6, fast_mode=True, channel_axis=-1, preserve_range=True)
    return out.astype(np.float32)


def denoise_nlm_oracle(noisy: np.ndarray, clean: np.ndarray, h_grid: tuple[float, ...]) -> tuple[np.ndarray, float, float]:
    """Non-local means of an (H, W, 3) linear raw with ``h`` picked by an oracle.

    ``h`` runs over ``h_grid`` times the true RMS noise (noisy - clean) and the one
    with the best raw PSNR against ``clean`` wins. Returns the denoised image, its
    ``h`` as a multiple of that noise, and the noise.
    """
    sigma = float(np.std(noisy - clean))
    tries = [(raw_psnr(d, clean), f, d) for f in h_grid for d in [_nlm(noisy, f * sigma, sigma)]]
    _, factor, best = max(tries, key=lambda t: t[0])
    return best, factor, sigma


BM3D_SIGMA_GRID = (0.8, 1.0, 1.2, 1.5, 2.0)
"""BM3D strengths the baseline tries, as multiples of the stabilised noise's unit std."""


def fit_noise_model(noisy: np.ndarray, clean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) a and (3,) b of the per-channel noise variance a * clean + b, fitted to the true noise.

    An oracle, as the NLM baseline's sigma is: least squares of (noisy - clean)^2
    on clean over every pixel of the (H, W, 3) view.
    """
    a, b = np.empty(3), np.empty(3)
    for c in range(3):
        x = clean[..., c].ravel().astype(np.float64)
        design = np.stack([x, np.ones_like(x)], axis=1)
        a[c], b[c] = np.linalg.lstsq(design, np.square(noisy[..., c] - clean[..., c]).ravel().astype(np.float64), rcond=None)[0]
    return np.maximum(a, 1e-9), np.maximum(b, 0.0)


def anscombe_from_raw(raw: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Generalised Anscombe transform of (H, W, 3) raw with variance a x + b: noise of unit std."""
    return (2.0 / a) * np.sqrt(np.maximum(a * raw + 0.375 * a * a + b, 0.0))


def raw_from_anscombe(z: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The asymptotically unbiased inverse of :func:`anscombe_from_raw` (1/8 where the forward has 3/8)."""
    return (np.square(0.5 * a * z) - 0.125 * a * a - b) / a


def denoise_bm3d_oracle(noisy: np.ndarray, clean: np.ndarray, sigma_grid: tuple[float, ...] = BM3D_SIGMA_GRID) -> tuple[np.ndarray, float]:
    """BM3D of an (H, W, 3) linear raw, through a variance-stabilising transform, strength by an oracle.

    The shot-and-read noise of a raw grows with the signal, and BM3D assumes noise
    of one std everywhere, so the view goes through the generalised Anscombe
    transform of its (oracle-fitted) noise model, BM3D (``bm3d_rgb``, opponent
    colour) at each strength of ``sigma_grid``, and back; the strength with the
    best raw PSNR against ``clean`` wins. Returns the denoised image and that strength.
    Needs the ``bm3d`` package (``pip install -e '.[bench]'``).
    """
    try:
        import bm3d
    except ImportError as err:
        raise SystemExit("the BM3D baseline needs the bench extra: .venv/bin/pip install -e '.[bench]'") from err
    a, b = fit_noise_model(noisy, clean)
    z = anscombe_from_raw(noisy.astype(np.float64), a, b)
    tries = []
    for f in sigma_grid:
        out = raw_from_anscombe(np.asarray(bm3d.bm3d_rgb(z, f, colorspace="opp"), np.float64), a, b).astype(np.float32)
        tries.append((raw_psnr(out, clean), f, out))
    _, factor, best = max(tries, key=lambda t: t[0])
    return best, factor


def _developed_view(img: np.ndarray, m: np.ndarray, gain: float) -> np.ndarray:
    lin = np.clip((img @ m.T) * np.float32(gain), 0.0, 1.0).astype(np.float32)
    return np.asarray(linear_to_srgb(lin))


def _cropped_8bit_psnr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.round(a * 255.0) / 255.0, np.round(b * 255.0) / 255.0
    if min(a.shape[:2]) > 4 * CROP:
        a, b = a[CROP:-CROP, CROP:-CROP], b[CROP:-CROP, CROP:-CROP]
    return psnr(a, b)


def baselines(held: HeldOutSet, h_grid: tuple[float, ...]) -> dict[str, Any]:
    """Noisy input and oracle-tuned NLM (raw and sRGB), full images and at the sampled pixels."""
    noisy_full: dict[str, list[float]] = {"raw_psnr": [], "srgb_psnr": []}
    nlm_raw: dict[str, list[float]] = {"raw_psnr": [], "srgb_psnr": [], "h_over_sigma": [], "sigma": []}
    nlm_srgb: dict[str, list[float]] = {"srgb_psnr": [], "h_over_sigma": [], "sigma": []}
    raw_denoised = []
    for k in range(len(held.indices)):
        noisy, clean, m, gain = held.noisy[k], held.clean[k], held.rec709[k], float(held.gains[k])
        noisy_full["raw_psnr"].append(raw_psnr(noisy, clean))
        noisy_full["srgb_psnr"].append(srgb_protocol(noisy, clean, m)["psnr"])
        denoised, factor, sigma = denoise_nlm_oracle(noisy, clean, h_grid)
        raw_denoised.append(denoised)
        nlm_raw["raw_psnr"].append(raw_psnr(denoised, clean))
        nlm_raw["srgb_psnr"].append(srgb_protocol(denoised, clean, m)["psnr"])
        nlm_raw["h_over_sigma"].append(factor)
        nlm_raw["sigma"].append(sigma)
        dev_noisy, dev_clean = _developed_view(noisy, m, gain), _developed_view(clean, m, gain)
        s_sigma = float(np.std(dev_noisy - dev_clean))
        tries_s = [(_cropped_8bit_psnr(np.clip(_nlm(dev_noisy, f * s_sigma, s_sigma), 0.0, 1.0), dev_clean), f) for f in h_grid]
        best_s = max(tries_s, key=lambda t: t[0])
        nlm_srgb["srgb_psnr"].append(best_s[0])
        nlm_srgb["h_over_sigma"].append(best_s[1])
        nlm_srgb["sigma"].append(s_sigma)
    mean = lambda d: {k: float(np.mean(v)) for k, v in d.items()}  # noqa: E731
    return {
        "noisy": {"full": mean(noisy_full), "sample": sample_scores(held.sample(held.noisy), held)},
        "nlm_raw": {"full": mean(nlm_raw), "per_view": nlm_raw, "sample": sample_scores(held.sample(np.stack(raw_denoised)), held)},
        "nlm_srgb": {"full": mean(nlm_srgb), "per_view": nlm_srgb},
        "h_grid_over_sigma": list(h_grid),
    }


def time_to_reach(curve: list[dict[str, Any]], level: float, clock: str, key: str = "raw_psnr") -> dict[str, float | None]:
    """First time on ``clock`` a curve's ``key`` reaches ``level``: at an evaluation, and interpolated before it."""
    for k, point in enumerate(curve):
        if point[key] >= level:
            if k == 0:
                return {"at_eval_s": 0.0, "interpolated_s": 0.0}
            prev = curve[k - 1]
            f = (level - prev[key]) / max(point[key] - prev[key], 1e-12)
            return {"at_eval_s": point[clock], "interpolated_s": prev[clock] + f * (point[clock] - prev[clock])}
    return {"at_eval_s": None, "interpolated_s": None}
