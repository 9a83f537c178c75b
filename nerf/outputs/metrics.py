"""Image metrics for held-out views: raw-space PSNR and the RawNeRF sRGB protocol.

Images are (H, W, 3) float arrays on the host (numpy).

- :func:`affine_fit`: per-channel least-squares a * x + b ~ y, so that a global
  exposure or black-level offset between estimate and reference does not count.
- :func:`raw_psnr`: PSNR in linear raw space (peak 1 = white) after that fit.
- :func:`srgb_protocol`: the reference protocol: the fitted estimate and the target
  are developed to sRGB with the target's 97th percentile mapped to white,
  quantised to 8 bits, a 16-pixel border cropped, then PSNR and SSIM.

SSIM is Wang et al. (2004): 11x11 Gaussian window of sigma 1.5, K1 0.01, K2 0.03,
averaged over channels, computed here with scipy so no extra dependency is needed.
"""

from __future__ import annotations

import numpy as np


def affine_fit(estimate: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The per-channel affine map of ``estimate`` closest to ``target`` (float64 fit, float32 out)."""
    x = estimate.reshape(-1, estimate.shape[-1]).astype(np.float64)
    y = target.reshape(-1, target.shape[-1]).astype(np.float64)
    out = np.empty_like(x)
    for c in range(x.shape[1]):
        a = np.stack([x[:, c], np.ones_like(x[:, c])], axis=1)
        coef, *_ = np.linalg.lstsq(a, y[:, c], rcond=None)
        out[:, c] = a @ coef
    return out.reshape(estimate.shape).astype(np.float32)


def psnr(estimate: np.ndarray, target: np.ndarray, peak: float = 1.0) -> float:
    mse = float(np.mean(np.square(estimate.astype(np.float64) - target.astype(np.float64))))
    return float("inf") if mse == 0 else float(10.0 * np.log10(peak * peak / mse))


def raw_psnr(estimate: np.ndarray, target: np.ndarray) -> float:
    """Linear-space PSNR (white = 1) of the affinely fitted estimate."""
    return psnr(affine_fit(estimate, target), target)


def ssim(a: np.ndarray, b: np.ndarray, peak: float = 1.0) -> float:
    """Mean SSIM of two (H, W, C) images."""
    from scipy.ndimage import gaussian_filter

    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2
    values = []
    for c in range(a.shape[-1]):
        x, y = a[..., c].astype(np.float64), b[..., c].astype(np.float64)

        def blur(z: np.ndarray) -> np.ndarray:
            return gaussian_filter(z, 1.5, truncate=3.5)

        mx, my = blur(x), blur(y)
        sxx, syy, sxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
        s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
        values.append(float(s[5:-5, 5:-5].mean()) if min(s.shape) > 10 else float(s.mean()))
    return float(np.mean(values))


def _develop_protocol(img: np.ndarray, camera_to_srgb: np.ndarray, gain: float) -> np.ndarray:
    lin = np.clip((img.astype(np.float64) @ np.asarray(camera_to_srgb, np.float64).T) * gain, 0.0, 1.0)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
    return np.round(srgb * 255.0) / 255.0


def srgb_protocol(
    estimate: np.ndarray, target: np.ndarray, camera_to_srgb: np.ndarray, percentile: float = 97.0, crop: int = 16
) -> dict[str, float]:
    """sRGB PSNR and SSIM by the RawNeRF protocol (see the module docstring)."""
    fitted = affine_fit(estimate, target)
    lin_target = np.asarray(target, np.float64) @ np.asarray(camera_to_srgb, np.float64).T
    white = float(np.percentile(lin_target, percentile))
    gain = 1.0 / white if white > 0 else 1.0
    a = _develop_protocol(fitted, camera_to_srgb, gain)
    b = _develop_protocol(target, camera_to_srgb, gain)
    if crop and min(a.shape[:2]) > 4 * crop:
        a, b = a[crop:-crop, crop:-crop], b[crop:-crop, crop:-crop]
    return {"psnr": psnr(a, b), "ssim": ssim(a, b)}
