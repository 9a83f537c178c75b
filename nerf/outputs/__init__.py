"""Outputs of a trained run: scoring, reports and rendered views.

- :mod:`.evaluate`: held-out views rendered and scored (``metrics.json``);
- :mod:`.metrics`: raw and sRGB PSNR / SSIM; :mod:`.report`: plots and summaries;
- :mod:`.views`: loading a run and the views to render (held-out, training, paths);
- :mod:`.export`: views developed to linear EXR, sRGB and depth.
"""
