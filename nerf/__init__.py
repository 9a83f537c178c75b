"""RawNeRF in JAX: a radiance field fitted to noisy linear raw frames, and what it renders.

Three rooms, each importing only the ones before it:

- :mod:`.model`: what is fitted and how it predicts a raw pixel (field, rendering,
  the camera's observation, the raw loss, the optional parts);
- :mod:`.training`: from a dataset to a run directory (the run's config, presets,
  the plan, the jitted step, the loop, checkpoints; :mod:`.training.rundir` owns
  the run directory's layout and reads a trained run back);
- :mod:`.outputs`: what a trained run gives back (held-out scores, plots, views,
  EXR / sRGB / depth export).

The package modules import nothing on their own, so ``rawnerf.nerf.training.config``
(the run's config, handed to the command line) loads without JAX.
"""
