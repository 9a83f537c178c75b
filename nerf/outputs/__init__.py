"""Outputs of a trained run: scoring, reports and rendered views.

- :mod:`.evaluate`: held-out views rendered and scored (``metrics.json``);
- :mod:`.metrics`: raw and sRGB PSNR / SSIM; :mod:`.report`: plots and summaries;
- :mod:`.views`: the views to render (held-out, training, camera paths) and their poses
  (a run itself is read by :func:`rawnerf.nerf.training.rundir.load_run`);
- :mod:`.export`: views developed to linear EXR, sRGB and depth.
"""
